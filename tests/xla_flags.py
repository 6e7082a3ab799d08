"""The XLA flags of the suite and of the subprocesses its tests start.

The suite compiles with XLA:CPU's older loop emitters (``--xla_cpu_use_fusion_emitters=false``): most of its time
is compiling, and they compile about a third faster than the default MLIR fusion emitters (the same programs,
rounded differently: ``benchmarks/xla_settings.py``, setting "classic"). Claims that rest on the rounding being
the same in two compiled programs (bit-identical results whatever the chunk size or device count) are checked
under XLA's defaults, in processes started with :func:`subprocess_env` (``xla_defaults=True``): that is what a user's run compiles with.
"""

import os

CLASSIC_EMITTERS = "--xla_cpu_use_fusion_emitters=false"


def use_classic_emitters() -> None:
    """Add the classic emitters to ``XLA_FLAGS`` (before jax starts its backend), unless
    ``RATTLEJAX_TEST_XLA_DEFAULTS=1`` asks for XLA's defaults."""
    flags = os.environ.get("XLA_FLAGS", "")
    if os.environ.get("RATTLEJAX_TEST_XLA_DEFAULTS", "0") != "1" and CLASSIC_EMITTERS not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {CLASSIC_EMITTERS}".strip()


def subprocess_env(devices: int = 1, *, xla_defaults: bool = False, **extra: str) -> dict:
    """The environment of a subprocess on ``devices`` host CPU devices, with the suite's XLA flags or, with
    ``xla_defaults``, XLA's defaults (the classic emitters removed); ``extra`` variables added."""
    env = dict(os.environ, **extra)
    flags = [f for f in env.get("XLA_FLAGS", "").split()
             if "device_count" not in f and not (xla_defaults and f == CLASSIC_EMITTERS)]
    env["XLA_FLAGS"] = " ".join(flags + [f"--xla_force_host_platform_device_count={devices}"])
    return env
