import os
import sys

sys.path.insert(0, os.path.dirname(__file__))

# XLA:CPU's classic emitters for the suite (it spends most of its time compiling): tests/xla_flags.py. Before the
# first jax computation: XLA reads XLA_FLAGS when jax starts its backend; the tests' subprocesses inherit it
from xla_flags import use_classic_emitters  # noqa: E402

use_classic_emitters()

if os.environ.get("RATTLEJAX_TYPECHECK", "0") == "1":
    # run-time checks of the jaxtyping annotations (shapes and dtypes) of every rattlejax function and
    # dataclass, as diffrax runs its tests: the hook must be installed before rattlejax is first imported
    from jaxtyping import install_import_hook

    install_import_hook("rattlejax", "beartype.beartype")

import rattlejax  # noqa: E402,F401  (switches float64 on before any test builds arrays)

# compiled programs kept on disk and shared by the workers and by .ci/run's later stages (RATTLEJAX_COMPILATION_CACHE
# names the folder; "off" keeps it off): most of the suite's time is compiling
rattlejax.enable_compilation_cache()

# The files that take the longest (seconds of one worker, measured with ``--durations=0`` on this 2-core machine,
# 2026-12-21, classic emitters: 130, 72, 54, 42, 40, 39, 38, 37, 33, 32, 29, 28, 26, 25, 25, 21), first: under
# ``--dist loadfile`` the workers take files in collection order as they free up, so a long file collected last
# (alphabetically test_sensitivity.py is near the end) left one worker running it alone at the end
HEAVY_FIRST = ("test_sensitivity.py", "test_ensemble.py", "test_affine_devices.py", "test_solve_behaviour.py",
               "test_member_engine.py", "test_driveline_engine.py", "test_lyapunov.py",
               "test_cli_studies.py", "test_driveline_ensemble.py", "test_solve_closed_form.py",
               "test_lyapunov_driveline.py", "test_analysis.py", "test_driveline.py", "test_cli_dynamics.py",
               "test_cli.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    # a stable sort: the tests of one file keep their order
    items.sort(key=lambda item: rank.get(os.path.basename(str(item.fspath)), len(rank)))


# RATTLEJAX_COMPILE_REPORT=FOLDER: one JSON-lines file per worker with every trace, lowering and compilation (jax's
# monitoring events: seconds, function, test), to see which tests spend their time compiling and on what
_REPORT = os.environ.get("RATTLEJAX_COMPILE_REPORT")
if _REPORT:
    import json

    from jax import monitoring

    _CURRENT = ["(collection)"]
    _EVENTS = []
    monitoring.register_event_duration_secs_listener(
        lambda name, dur, **kw: _EVENTS.append((_CURRENT[0], name.rsplit("/", 1)[-1], kw.get("fun_name", ""), dur)))

    def pytest_runtest_setup(item):
        _CURRENT[0] = item.nodeid

    def pytest_sessionfinish(session, exitstatus):
        os.makedirs(_REPORT, exist_ok=True)
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(os.path.join(_REPORT, f"{worker}.jsonl"), "w") as f:
            for test, event, fun, dur in _EVENTS:
                f.write(json.dumps(dict(test=test, event=event, fun=fun, seconds=dur)) + "\n")
