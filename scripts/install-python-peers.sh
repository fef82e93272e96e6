#!/usr/bin/env bash
# Installs the Python peers of the tests into the project's own folder `.peers/python`
# (gitignored; never a dependency of the Rust build): numpy and safetensors, which the
# numpy reference forward pass of docs/model-format.md needs, and iceoryx2 0.10.0 (the
# Python binding of the Rust crate's version, same wire format), which `python/uuv_bus` and
# `cargo test -p uuv-e2e --test python_bus` use to read a running set's bus (docs/integration.md), and
# pymavlink 2.4.50, which the fake ArduSub `python/tools/fake_ardusub.py` of
# `cargo test -p uuv-e2e --test mavlink` speaks MAVLink with, and cyclonedds 11.0.1 (Eclipse
# Cyclone DDS, its C library bundled in the manylinux wheel: no system package), the DDS
# stack of the ROS 2 peer `python/tools/ros2_peer.py` of `cargo test -p uuv-e2e --test ros2`.
# `cargo test -p uuv-lab --test infer_reference` runs that script against `uuv-lab infer --raw` on every committed model
# when they are importable (from here, else from the system), and skips that one check with a
# printed reason otherwise (its Rust twin always runs). Idempotent; about 30 s on a fresh
# machine (wheels from PyPI).
#
#   scripts/install-python-peers.sh            # then: cargo test -p uuv-lab --test infer_reference
set -euo pipefail
cd "$(dirname "$0")/.."
target=.peers/python
if PYTHONPATH=$target python3 -c 'import numpy, safetensors, iceoryx2, pymavlink.mavutil, cyclonedds.domain' 2>/dev/null; then
    echo "python peers already in $target"
    exit 0
fi
mkdir -p "$target"
python3 -m pip install --quiet --disable-pip-version-check --no-warn-script-location --root-user-action=ignore \
    --target "$target" numpy==2.4.6 safetensors==0.8.0 iceoryx2==0.10.0 pymavlink==2.4.50 cyclonedds==11.0.1
PYTHONPATH=$target python3 -c 'import numpy, safetensors, importlib.metadata as m; import iceoryx2, pymavlink.mavutil, cyclonedds.domain; print("python peers in '"$target"': numpy", numpy.__version__, "safetensors", safetensors.__version__, "iceoryx2", m.version("iceoryx2"), "pymavlink", m.version("pymavlink"), "cyclonedds", m.version("cyclonedds"))'
