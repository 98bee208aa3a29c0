"""What several test files share."""

import os
import subprocess
import sys


def run_on_two_cpu_devices(script: str, *args: str, timeout: int = 900):
    """Run `python -c script *args` on two CPU devices (a fresh process); assert it worked.

    The device count is fixed when JAX starts, so two devices need their own process
    (`--xla_force_host_platform_device_count=2`; one thread each, as one device is).
    """
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS="--xla_force_host_platform_device_count=2 --xla_cpu_multi_thread_eigen=false",
    )
    done = subprocess.run(
        [sys.executable, "-c", script, *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return done
