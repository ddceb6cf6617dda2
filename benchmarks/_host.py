"""The host-speed lines every benchmark prints beside its figures (``../shared/tools/host-speed.py``:
band LU, small dense LU and memory bandwidth of this host against the reference host's)."""

import subprocess
import sys
from pathlib import Path

HOST_SPEED = Path(__file__).resolve().parents[2] / "shared" / "tools" / "host-speed.py"


def print_host_speed() -> None:
    if HOST_SPEED.exists():
        subprocess.run([sys.executable, str(HOST_SPEED)], check=False)
    else:
        print(f"(host speed not measured: {HOST_SPEED} is missing)")
