#!/bin/sh
# install.sh: install rhex-servo on the robot (as root), or into a staging tree with --prefix.
#
#   deploy/install.sh [--prefix DIR] [--dry-run] [--no-venv] [--python PYTHON]
#
#   --prefix DIR   install under DIR instead of / (a staging tree or an image; no systemctl); as root, the
#                  users go into DIR/etc/passwd and the files get their owners (systemd-sysusers/-tmpfiles --root)
#   --dry-run      print every step, change nothing
#   --no-venv      do not create /opt/rhex-servo or pip-install the package (units, config, certificates only)
#   --python P     the interpreter for the venv (default python3; the project needs 3.11 or 3.12)
#
# Steps: one system user per unit (rhex-router, rhex-capture, ..., group rhex-servo; sysusers.d/rhex-servo.conf,
# applied by systemd-sysusers); a venv in /opt/rhex-servo with this package installed; the units in
# /etc/systemd/system; /etc/rhex-servo/robot.toml (kept if present: the new default is written next to it as
# robot.toml.dist); certificates in /etc/rhex-servo/certs (made by make-certs.sh unless present); tmpfiles and
# the can0 network file; `systemd-tmpfiles --create`, which gives each unit's key to its user alone (mode
# 0400) and the configuration to the group; `systemctl daemon-reload`. Running it again changes only what
# differs. Nothing is enabled or started: see docs/deployment.md.
set -eu

here=$(cd "$(dirname "$0")" && pwd)
src=$(dirname "$here")
prefix=""
dry=0
venv=1
python=python3

while [ $# -gt 0 ]; do
    case "$1" in
        --prefix) prefix=${2%/}; shift 2 ;;
        --dry-run) dry=1; shift ;;
        --no-venv) venv=0; shift ;;
        --python) python=$2; shift 2 ;;
        -h|--help) sed -n '2,22p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "install.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done

live=0
[ -z "$prefix" ] && live=1
if [ "$live" = 1 ] && [ "$dry" = 0 ] && [ "$(id -u)" != 0 ]; then
    echo "install.sh: installing into / needs root (or use --prefix DIR / --dry-run)" >&2
    exit 1
fi

say() { echo "install.sh: $*"; }
run() {
    if [ "$dry" = 1 ]; then echo "+ $*"; else "$@"; fi
}
# put SRC DST MODE: install a file if it is missing or differs
put() {
    if [ -f "$2" ] && cmp -s "$1" "$2"; then
        say "unchanged $2"
    else
        run install -D -m "$3" "$1" "$2"
    fi
}

opt="$prefix/opt/rhex-servo"
etc="$prefix/etc/rhex-servo"
units="$prefix/etc/systemd/system"

# Users and ownership are applied by systemd's own tools (idempotent: an existing user or a right mode is
# left alone); into the staging root with --prefix, which needs root to chown (else the target's boot does it:
# systemd-sysusers.service and systemd-tmpfiles-setup.service read the same two files).
own=1
root_opt=""
if [ "$live" = 0 ]; then
    root_opt="--root=$prefix"
    if [ "$(id -u)" != 0 ] && [ "$dry" = 0 ]; then
        own=0
    fi
fi
for tool in systemd-sysusers systemd-tmpfiles; do
    if [ "$own" = 1 ] && ! command -v "$tool" >/dev/null 2>&1; then
        echo "install.sh: $tool is not on PATH (package systemd): it creates the users and sets the owners" >&2
        exit 1
    fi
done

# 1. the users: one per unit, in the group rhex-servo
put "$here/sysusers.d/rhex-servo.conf" "$prefix/usr/lib/sysusers.d/rhex-servo.conf" 0644
if [ "$own" = 1 ]; then
    [ -d "$prefix/etc" ] || run install -d -m 0755 "$prefix/etc"  # where systemd-sysusers --root writes passwd
    # shellcheck disable=SC2086  # $root_opt is empty or one word
    run systemd-sysusers $root_opt "$prefix/usr/lib/sysusers.d/rhex-servo.conf"
else
    say "--prefix as $(id -un): users not created (the target's systemd-sysusers does it at boot)"
fi

# 2. the venv with the package
if [ "$venv" = 1 ]; then
    [ -x "$opt/bin/python" ] || run "$python" -m venv "$opt"
    run "$opt/bin/python" -m pip install --quiet --upgrade "$src"
else
    say "--no-venv: not installing the package into $opt"
fi
for doc in deployment.md security.md; do
    [ -f "$src/docs/$doc" ] && put "$src/docs/$doc" "$opt/share/doc/$doc" 0644
done

# 3. units, tmpfiles, network
for unit in "$here"/systemd/*.service "$here"/systemd/*.target; do
    put "$unit" "$units/$(basename "$unit")" 0644
done
put "$here/tmpfiles.d/rhex-servo.conf" "$prefix/usr/lib/tmpfiles.d/rhex-servo.conf" 0644
put "$here/udev/70-rhex-servo.rules" "$prefix/etc/udev/rules.d/70-rhex-servo.rules" 0644
if [ -f "$prefix/etc/systemd/network/80-can0.network" ]; then
    say "kept $prefix/etc/systemd/network/80-can0.network"
else
    put "$here/network/80-can0.network" "$prefix/etc/systemd/network/80-can0.network" 0644
fi

# 4. configuration: never overwrite the robot's own
if [ -f "$etc/robot.toml" ]; then
    if cmp -s "$here/etc/rhex-servo/robot.toml" "$etc/robot.toml"; then
        say "unchanged $etc/robot.toml"
    else
        say "kept $etc/robot.toml (local changes); the shipped default is $etc/robot.toml.dist"
        put "$here/etc/rhex-servo/robot.toml" "$etc/robot.toml.dist" 0644
    fi
else
    put "$here/etc/rhex-servo/robot.toml" "$etc/robot.toml" 0644
fi
[ -d "$etc/calibration" ] || run install -d -m 0750 "$etc/calibration"

# 5. certificates (kept if present; make-certs.sh adds only what is missing)
run sh "$here/make-certs.sh" --out "$etc/certs"

# 6. owners and modes: each unit's key to its user alone (0400), the configuration and the certificate
# directory to the group rhex-servo, ca.key and operator.key to root (tmpfiles.d/rhex-servo.conf)
if [ "$own" = 1 ]; then
    # shellcheck disable=SC2086
    run systemd-tmpfiles --create $root_opt "$prefix/usr/lib/tmpfiles.d/rhex-servo.conf"
else
    say "--prefix as $(id -un): owners not set (the target's systemd-tmpfiles does it at boot)"
    run chmod 0700 "$etc/certs"
fi

# 7. tell systemd
if [ "$live" = 1 ] && [ -d /run/systemd/system ]; then
    run systemctl daemon-reload
    if command -v udevadm >/dev/null 2>&1; then  # the group of /dev/cpu_dma_latency now, not at next boot
        run udevadm control --reload
        run udevadm trigger --name-match=cpu_dma_latency
    fi
    say "done. Calibrate (rhex-servo calibrate), then: systemctl enable --now rhex-servo.target"
else
    say "done (systemd not running here, or --prefix: no daemon-reload)"
fi
