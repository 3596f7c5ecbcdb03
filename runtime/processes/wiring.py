"""Configuration sections → the objects the processes compose (one place, so every process agrees).

Each function reads a :class:`~runtime.config.RobotConfig` and builds a domain object from the other
packages; nothing here computes anything of its own. Problems that only show when a referenced file is
read (a calibration of another size, a missing colour table) raise :class:`~runtime.config.ConfigError`
naming the field, so the process exits with code 2 like for any other bad configuration.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from control.camera_map import Landmark
from control.errors import LandmarkError
from drivers.camera_sources import CaptureSettings
from drivers.can_bus import CanBusConfig, CanConfigError, CanLink
from drivers.gait_driver import GaitDriverConfig
from runtime import netns
from runtime.config import ConfigError, RobotConfig, same_named
from runtime.logs import StructLogger
from sim_backend.camera_model import CameraModel
from sim_backend.motor_stack import MotorStackConfig
from sim_backend.render import BeaconStyle, Renderer, Scene, color_samples
from sim_backend.robot_model import RobotModelConfig
from vision.calibration_io import CameraCalibration, load_camera_calibration
from vision.color_lut import ColorTable, build_color_table, load_color_table
from vision.errors import VisionError
from vision.pipeline import BeaconPipeline, PipelineConfig

# python-can interfaces that take their bit rate from the OS or have none (udp_multicast, virtual).
_NO_BITRATE_INTERFACES = frozenset({"socketcan", "udp_multicast", "virtual"})


def landmark(cfg: RobotConfig) -> Landmark:
    """``[landmark]`` ρ₁, ρ₂, α → control.camera_map.Landmark."""
    lm = cfg.landmark
    try:
        return Landmark(lm.rho1_m, lm.rho2_m, lm.alpha_rad)
    except LandmarkError as e:
        raise ConfigError(f"landmark: {e}") from None


def beacon_points(cfg: RobotConfig) -> np.ndarray:
    """World positions (3, 3) of the beacons' centres (x, y from eq. 1, z = ``beacon_height_m``), m."""
    b = landmark(cfg).beacons
    return np.column_stack([b, np.full(3, cfg.landmark.beacon_height_m)])


def camera_model(cfg: RobotConfig) -> CameraModel:
    """``[camera]`` → the simulated camera model (intrinsics, distortion, mount)."""
    c = cfg.camera
    return CameraModel(
        **same_named(c, "width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px", "mount_height_m",
                     "mount_roll_rad", "mount_pitch_rad"),
        dist_coeffs=c.distortion,
    )


def renderer_factory(cfg: RobotConfig) -> Callable[[], Renderer]:
    """A factory of the simulated camera's renderer for this configuration (textures are made when called)."""

    def build() -> Renderer:
        lm = cfg.landmark
        styles = tuple(
            BeaconStyle(radius_m=lm.beacon_radius_m, height_m=2.0 * lm.beacon_height_m, bgr=bgr)
            for bgr in lm.beacon_colors_bgr
        )
        return Renderer(camera_model(cfg), Scene(landmark=landmark(cfg), beacons=styles))  # type: ignore[arg-type]

    return build


def camera_calibration(cfg: RobotConfig) -> tuple[CameraCalibration, str]:
    """The calibration file of ``[vision] camera_calibration_path``, else ``[camera]``; with its origin."""
    path = cfg.vision.camera_calibration_path
    if not path:
        return camera_model(cfg).calibration(), "[camera] section"
    try:
        cal = load_camera_calibration(path)
    except VisionError as e:
        raise ConfigError(f"vision.camera_calibration_path: {e}") from None
    if cal.size != (cfg.camera.width_px, cfg.camera.height_px):
        raise ConfigError(
            f"vision.camera_calibration_path: {path} is for {cal.size[0]}×{cal.size[1]} images, "
            f"camera.width_px×height_px is {cfg.camera.width_px}×{cfg.camera.height_px}"
        )
    return cal, path


def color_table(cfg: RobotConfig) -> tuple[ColorTable, str]:
    """The table of ``[vision] color_table_path``, else one learnt from the simulated camera's beacons.

    The fallback renders the configured scene (sim_backend.render.color_samples) — right for the simulated
    camera, a guess for a real one; the returned origin says which was used, for the log.
    """
    path = cfg.vision.color_table_path
    if path:
        try:
            return load_color_table(path), path
        except VisionError as e:
            raise ConfigError(f"vision.color_table_path: {e}") from None
    table = build_color_table(color_samples(renderer_factory(cfg)()))
    return table, "built from the simulated camera's rendered beacons (sim_backend.render.color_samples)"


def pipeline_config(cfg: RobotConfig) -> PipelineConfig:
    """``[vision]`` thresholds → vision.pipeline.PipelineConfig (same field names)."""
    return PipelineConfig(
        **same_named(cfg.vision, "min_area_px", "ambiguity_ratio", "merge_fraction", "edge_margin_px", "dark_luma",
                     "max_roll_rad", "collinear_tol", "min_relative_aspect", "downsample", "refine", "roll_formula",
                     "pitch_compensation"),
    )


def beacon_pipeline(cfg: RobotConfig) -> tuple[BeaconPipeline, str, str]:
    """The vision pipeline of this configuration, with the origins of its calibration and colour table."""
    cal, cal_origin = camera_calibration(cfg)
    table, table_origin = color_table(cfg)
    return BeaconPipeline(cal, table, pipeline_config(cfg)), cal_origin, table_origin


def capture_settings(cfg: RobotConfig, source: str | None = None) -> CaptureSettings:
    """``[capture]`` (``source`` overrides ``capture.source``) with the image size of ``[camera]`` and the
    simulated sensor noise of ``[sim_robot]``."""
    c = cfg.capture
    return CaptureSettings(
        **same_named(c, "device", "replay_path", "rate_hz", "loop_replay"),
        source=c.source if source is None else source,
        width_px=cfg.camera.width_px,
        height_px=cfg.camera.height_px,
        pixel_noise_std=cfg.sim_robot.pixel_noise_std,
    )


def can_bus_config(cfg: RobotConfig) -> CanBusConfig:
    """``[driver] can_*`` → the python-can bus both the driver and the motor-stack twin open."""
    d = cfg.driver
    options = {"port": d.can_port} if d.can_interface == "udp_multicast" else {}
    bitrate = None if d.can_interface in _NO_BITRATE_INTERFACES else d.can_bitrate
    return CanBusConfig(
        interface=d.can_interface,
        channel=d.can_channel,
        bitrate=bitrate,
        options=options,
        source="[driver] can_interface/can_channel/can_port",
    )


def open_can_link(cfg: RobotConfig, log: StructLogger) -> CanLink:
    """Open the configured CAN bus: ConfigError for a bad field, CanLinkError if it cannot be opened.

    udp_multicast outside a private network namespace (runtime.netns) is allowed — a motor stack on
    ethernet needs it — but logged, since its frames then reach the local network.
    """
    bus = can_bus_config(cfg)
    if bus.interface == "udp_multicast" and not netns.in_private_netns():
        log.warning(
            "udp_multicast outside a private network namespace",
            bus=bus.describe(),
            detail="frames reach the local network; use it only on a network meant for it",
        )
    try:
        return CanLink.open(bus)
    except CanConfigError as e:
        raise ConfigError(str(e)) from None


def gait_driver_config(cfg: RobotConfig) -> GaitDriverConfig:
    """``[driver]`` and ``[gait]`` → the driver core's parameters (other fields keep drivers/ defaults)."""
    d, g = cfg.driver, cfg.gait
    return GaitDriverConfig(
        gait_speeds_mps=tuple(g.speeds_mps),
        allow_reverse=g.allow_reverse,
        max_turn_radps=g.max_turn_radps,
        timeout_s=d.deadman_timeout_s,
        command_rate_max_hz=d.max_command_rate_hz,
        command_refresh_hz=d.refresh_rate_hz,
        heartbeat_timeout_s=d.heartbeat_timeout_s,
        accept_replayed=simulated_bus(can_bus_config(cfg)),
        source="[driver]/[gait]",
    )


def simulated_bus(bus: CanBusConfig) -> bool:
    """True when the bus can only be the simulated backend: python-can's ``virtual`` bus, a ``vcan`` channel,
    or udp_multicast inside a private network namespace (as ``up --sim`` and the tests run it). udp_multicast
    on a real network may carry a motor stack on ethernet, so it is not simulated."""
    if bus.interface == "virtual":
        return True
    if bus.interface == "socketcan" and bus.channel.startswith("vcan"):
        return True
    return bus.interface == "udp_multicast" and netns.in_private_netns()


def motor_stack_config(cfg: RobotConfig) -> MotorStackConfig:
    """``[sim_robot]`` and ``[gait]`` → the motor-stack twin's parameters."""
    s = cfg.sim_robot
    return MotorStackConfig(
        watchdog_s=s.watchdog_timeout_s,
        physics_rate_hz=s.physics_rate_hz,
        truth_rate_hz=s.truth_rate_hz,
        gait_speeds_mps=tuple(cfg.gait.speeds_mps),
    )


def robot_model_config(cfg: RobotConfig) -> RobotModelConfig:
    """``[sim_robot]`` disturbances → the simulated body (slip std and gait pitch amplitude; the rest default)."""
    s = cfg.sim_robot
    return RobotModelConfig(slip_std=s.slip_std, pitch_amplitude_rad=s.pitch_amplitude_rad)

