"""The ``rattlejax`` command line."""

from __future__ import annotations

import argparse
import json
import re
import sys


def _demo(args) -> int:
    from .demo import run_demo

    if args.quick:
        _refuse_to_replace_a_full_run(args.out)
    summary = run_demo(args.out, quick=args.quick, periods=args.periods)
    print(json.dumps({k: summary[k] for k in ("impact_class", "contact_fractions", "mesh_force", "spectrum", "num_steps", "success")}, indent=2))
    print(f"wrote {', '.join(summary['outputs'])}")
    return 0 if summary["success"] else 1


def _modes(args) -> int:
    from .._models.driveline_defaults import default_driveline_parameters
    from .._models.modes import modes_table

    print("default neutral-gear idle driveline (Eq. 3), linearised in mesh contact:")
    print(modes_table(default_driveline_parameters(), mesh_stiffness=args.mesh_stiffness))
    return 0


EXAMPLES = {
    "simulate": "rattlejax simulate paper_fig4 --set parameters.zeta=0.01 --out out/sim",
    "sweep": "rattlejax sweep backlash_damping_sweep --set sweep.realisations=16 --out out/sweep",
    "bifurcation": "rattlejax bifurcation fig5_bifurcation --set bifurcation.mode=continuation",
    "lyapunov": "rattlejax lyapunov lyapunov_paper --set parameters.zeta=0.01",
    "montecarlo": "rattlejax montecarlo iso_montecarlo --set pitch.grade=8 --set montecarlo.n=1024",
    "sensitivity": "rattlejax sensitivity clutch_sensitivity --set 'sensitivity.params=[\"clutch.k1\"]'",
    "reproduce": "rattlejax reproduce --out paper-figures",
    "orbits": "rattlejax orbits zeta1e-2_orbits --set solver.rtol=1e-12 --set solver.atol=1e-12",
    "basins": "rattlejax basins zeta1e-2_basins --set 'basins.phases=[0.0, 0.25, 0.5, 0.75]'",
}


def _refuse_to_replace_a_full_run(out) -> None:
    """A --quick run into a folder that holds a full run's results would replace them (its store is kept apart, its
    summary and dataset are not): refused, before anything is computed."""
    from pathlib import Path

    from .study import StudyError

    held = Path(out) / "summary.json"
    try:
        full = held.is_file() and json.loads(held.read_text()).get("quick") in (False, "false")
    except (OSError, ValueError, AttributeError):
        full = False  # not a summary of ours: the output checks name it, if it is in the way
    if full:
        raise StudyError(f"--out = {str(out)!r} holds the results of a full run ({held} says quick = false), which "
                         f"--quick would replace: use another --out for the --quick run")


#: engine speeds above this [rad/s] (3000 rpm; idle is 600-1000 rpm, drive rattle up to about 3000) get a note
#: that the unit is rad/s: 800 meant as rpm runs at 7640 rpm without complaint, since it is a valid speed
SPEED_NOTE_ABOVE = 2 * 3.141592653589793 * 3000 / 60


def _note_engine_speed(data) -> None:
    """One stderr line when ``parameters.engine.speed`` is above 3000 rpm: its unit is rad/s, not rpm."""
    import math

    speed = data.get("parameters", {}).get("engine.speed")
    if isinstance(speed, (int, float)) and speed > SPEED_NOTE_ABOVE:
        print(f"rattlejax: parameters.engine.speed = {speed:g} rad/s = {speed * 60 / (2 * math.pi):.0f} rpm (the unit "
              f"is rad/s: {speed:g} rpm would be {speed * 2 * math.pi / 60:.4g} rad/s)", file=sys.stderr)


def _note_quick_spans(overrides, data) -> None:
    """One stderr line when --quick cuts a time span the user set with --set (it would be silent otherwise)."""
    from .commands import QUICK_SPAN
    from .study import _unquote

    # the key as apply_overrides reads it: time."duration" and time. duration set time.duration
    asked = {".".join(_unquote(part.strip()) for part in item.split("=", 1)[0].split(".")) for item in overrides}
    cut = [f"{key} = {data['time'][key[5:]]:g} runs as {QUICK_SPAN:g}" for key in ("time.transient", "time.duration")
           if key in asked and float(data.get("time", {}).get(key[5:], 0.0)) > QUICK_SPAN]
    if cut:
        print(f"rattlejax: --quick: {', '.join(cut)} (the quick span; drop --quick for the span you set)",
              file=sys.stderr)


def _run_study(args) -> int:
    from .commands import COMMANDS, EXIT_FAILED
    from .study import StudyError, load

    run, default = COMMANDS[args.command]
    if args.command == "reproduce":
        if args.study is not None or args.set:
            raise StudyError("reproduce takes no study file and no --set (it runs the paper's fixed cases); "
                             "allowed: --out, --quick, --no-progress")
        data, model, label = {}, None, "the paper's figures"
    else:
        data, model, label = load(args.study, default, args.set)
        _note_engine_speed(data)
    out = args.out or data.get("output", {}).get("folder") or f"rattlejax-{args.command}"
    if args.quick:
        _refuse_to_replace_a_full_run(out)
    summary = run(data, model, label, out, quick=args.quick, progress=not args.no_progress)
    if args.quick:  # after the run: a study the command refuses says why first, and only that
        _note_quick_spans(args.set, data)
    print(f"wrote {', '.join(['summary.json'] + list(summary.get('files', [])))} to {out}/")
    failures = summary.get("failures")
    if failures:
        reasons = "; ".join(failures["reasons"]) or "unknown"
        print(f"rattlejax: {failures['failed']} of {failures['total']} members failed ({reasons}); their metrics are "
              f"null in {out}/summary.json (exit code {EXIT_FAILED})", file=sys.stderr)
        return EXIT_FAILED
    if summary.get("ok") is False:  # a command that checks itself (sensitivity: the gradient against differences)
        print(f"rattlejax: the check failed: {summary.get('check', 'ok is false')}; see {out}/summary.json "
              f"(exit code {EXIT_FAILED})", file=sys.stderr)
        return EXIT_FAILED
    return 0


def _first_sentence(text: str) -> str:
    """The first sentence of a study file's leading comment block (its lines joined: a first line alone can stop
    mid-sentence)."""
    words = ""
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        words = f"{words} {line.lstrip('# ').strip()}".strip()
        end = re.search(r"\.(?=\s+[A-Z]|$)", words)  # not the period of "Eq. 7" or "Fig. 4"
        if end is not None:
            return words[:end.start() + 1]
    return words


def _studies(args) -> int:
    from .._paths import scalar_paths
    from .study import StudyError, build_model, builtin_studies

    studies = builtin_studies()
    if args.paths:
        from .._paths import get_path
        from .._models.path_units import UNITS

        model = build_model({"model": {"type": args.paths}})
        paths = scalar_paths(model)
        width = max(len(p) for p in paths)
        print(f"{'path':{width}s}  {'default':>12s}  unit")
        for path in paths:
            print(f"{path:{width}s}  {float(get_path(model, path)):12.6g}  {UNITS[args.paths].get(path, '')}")
        return 0
    if args.name is None:
        for name, text in studies.items():
            print(f"{name:24s} {_first_sentence(text)}")
        return 0
    if args.name not in studies:
        raise StudyError(f"study {args.name!r} is not built in; built-in: {', '.join(studies)}")
    print(studies[args.name], end="")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rattlejax",
        description="Gear-rattle simulation in JAX. Each study command takes a TOML study file (or the name of a "
                    "built-in one: rattlejax studies) and --set overrides, and writes a dataset, PNG figures and "
                    "summary.json into --out.",
        epilog="examples:\n  rattlejax demo\n  " + "\n  ".join(EXAMPLES.values())
               + "\n\nexit codes: 0 success, 1 the run failed, 2 bad configuration (nothing computed or written),\n"
                 "  3 members failed (results written, their metrics null), 130 interrupted (finished chunks kept)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser(
        "demo",
        help="solve the paper's Fig. 4 case from rest; write a figure and a JSON summary",
        description="Solve the paper's Fig. 4 case (Eq. 7, zeta=1e-3, eta=16.6666, uniform pitch deviations) from rest.",
    )
    demo.add_argument("--out", default="rattlejax-demo", help="output folder (default: rattlejax-demo)")
    demo.add_argument("--quick", action="store_true", help="short span (6 excitation periods)")
    demo.add_argument("--periods", type=int, default=None, help="span in excitation periods (default 40)")
    demo.set_defaults(func=_demo)
    helps = {
        "simulate": "one solve: time histories, spectrum, rattle metrics",
        "sweep": "an ensemble over a parameter grid times pitch realisations (chunked, resumable)",
        "bifurcation": "bifurcation diagram (Poincare samples) against one parameter",
        "lyapunov": "Lyapunov exponents by tangent-linear propagation",
        "montecarlo": "Monte Carlo over Gaussian pitch deviations (ISO 1328 class) with confidence intervals",
        "sensitivity": "gradient of the rattle intensity with finite-difference check, sweep and design",
        "reproduce": "the paper's figures (Figs. 3-5 type) and their numbers",
        "orbits": "periodic orbits by shooting with Floquet multipliers (a parameter list or a continued branch)",
        "basins": "basins of attraction over initial states and phases, with each attractor's largest exponent",
    }
    from .commands import COMMANDS

    for name, text in helps.items():
        fixed = name == "reproduce"  # the paper's fixed cases: no study to name or override
        p = sub.add_parser(name, help=text,
                           description=f"{text}." + (" It runs fixed cases: no study file, no --set." if fixed
                                                     else f" Default study: {COMMANDS[name][1]}."),
                           epilog=f"example:\n  {EXAMPLES[name]}", formatter_class=argparse.RawDescriptionHelpFormatter)
        # reproduce parses them too (hidden) so that it can say in one line why it refuses them
        p.add_argument("study", nargs="?", default=None,
                       help=argparse.SUPPRESS if fixed else
                       "a TOML study file or a built-in study name (rattlejax studies lists them)")
        p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                       help=argparse.SUPPRESS if fixed else
                       "override a study entry (value read as TOML), repeatable: --set parameters.zeta=0.01")
        p.add_argument("--out", default=None, help="output folder (default: [output] folder or rattlejax-<command>)")
        p.add_argument("--quick", action="store_true", help="a small version (short spans, few members) for a check")
        p.add_argument("--no-progress", action="store_true", help="no progress bar")
        p.set_defaults(func=_run_study)
    modes = sub.add_parser(
        "modes",
        help="natural frequencies of the default driveline for both clutch stages",
        description="Natural frequencies of the default driveline (Eq. 3) linearised in mesh contact.",
    )
    modes.add_argument("--mesh-stiffness", choices=("mean", "single"), default="mean",
                       help="mesh stiffness: cycle average of Eq. 8 (default) or one tooth pair")
    modes.set_defaults(func=_modes)
    studies = sub.add_parser("studies", help="list the built-in study files, or print one (to copy and edit)",
                             description="List the built-in study files, print one, or list a model's parameter paths.",
                             epilog="example:\n  rattlejax studies iso_montecarlo > my_study.toml",
                             formatter_class=argparse.RawDescriptionHelpFormatter)
    studies.add_argument("name", nargs="?", default=None, help="a built-in study to print")
    studies.add_argument("--paths", choices=("gear1dof", "driveline3dof", "driveline4dof"), default=None,
                         help="list the parameter paths [parameters] and --set accept for a model type")
    studies.set_defaults(func=_studies)
    return parser


#: Exit codes: 0 success; 1 the run itself failed (an error after the checks); 2 bad configuration (nothing was
#: computed or written); 3 the run finished but members or solves failed (results written, failed metrics null);
#: 130 interrupted (Ctrl-C; finished ensemble chunks are kept).
EXIT_CODES = {0: "success", 1: "run failed", 2: "bad configuration", 3: "members failed", 130: "interrupted"}


def host_devices() -> None:
    """One XLA host device per core for this process, unless ``XLA_FLAGS`` already sets a count or
    ``RATTLEJAX_HOST_DEVICES`` says otherwise (a number, or ``off``). Must run before jax starts its CPU backend
    (importing jax does not). The ensemble engines split each batch across the devices: XLA:CPU runs one device's
    program on one thread, so this is how a run uses the cores (measured 1.9-2.3x on 2 cores,
    ``benchmarks/peers.py``)."""
    import os

    flags = os.environ.get("XLA_FLAGS", "")
    want = os.environ.get("RATTLEJAX_HOST_DEVICES", "auto").strip().lower()
    if "xla_force_host_platform_device_count" in flags or want in ("off", "0", "1"):
        return
    try:
        n = int(want) if want != "auto" else len(os.sched_getaffinity(0))
    except (ValueError, AttributeError):
        n = os.cpu_count() or 1
    if n <= 1:
        return
    import jax

    try:  # jax refuses once a backend runs (main() called inside a process that has computed): leave it be
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        return
    # the same count for processes this one starts (they read it from the environment)
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def _terminate_as_interrupt():
    """SIGTERM (what batch schedulers and ``timeout`` send) takes Ctrl-C's path: the run stops where it is, its
    finished chunks stay in the store, its claims are released and it says so (exit code 130). Python's default
    ended the process at once: no message, and a claim left for the next run to find stale."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return False, None

    def stop(signum, frame):
        raise KeyboardInterrupt(f"terminated (signal {signum})")

    previous = signal.signal(signal.SIGTERM, stop)  # restored when main returns (None: set from C, the default)
    return True, signal.SIG_DFL if previous is None else previous


def main(argv: list[str] | None = None) -> int:
    host_devices()
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "periods", None) is not None and not 2 <= args.periods <= 100_000:
        # (the upper bound as the study files' spans: a longer demo asked for hundreds of GiB before it said so)
        parser.error(f"--periods = {args.periods} is out of range: allowed 2 <= --periods <= 100000")
    from .study import StudyError
    from .._compile_cache import enable_compilation_cache

    enable_compilation_cache()  # a second run of a study skips compiling (RATTLEJAX_COMPILATION_CACHE=off: not)
    installed, previous = _terminate_as_interrupt()
    import warnings

    show = warnings.formatwarning
    # a user reads "rattlejax: warning: ...", not the library's source path and line
    warnings.formatwarning = lambda message, category, *_, **__: f"rattlejax: warning: {message}\n"
    try:
        return args.func(args)
    except StudyError as exc:  # bad configuration, found before anything is compiled or written
        print(f"rattlejax: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # finished chunks stay in the store (the message says where)
        print(f"rattlejax: {str(exc) or 'interrupted'}", file=sys.stderr)
        return 130
    except (ValueError, OSError) as exc:  # the run itself failed (not the configuration)
        print(f"rattlejax: run failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except MemoryError as exc:  # numpy's allocation errors: a run larger than this host, said in a line
        print(f"rattlejax: run failed: out of memory ({exc}); ask for fewer members, samples or periods",
              file=sys.stderr)
        return 1
    finally:
        warnings.formatwarning = show
        if installed:
            import signal

            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    raise SystemExit(main())
