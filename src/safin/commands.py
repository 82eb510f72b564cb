"""Sub-commands of the ``safin`` CLI: argument parsing and calls into the library.

Each ``_add_*`` function declares one sub-command; its handler only converts arguments
and calls a library function, so everything is testable in-process via
``safin.cli.main([...])``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from safin.cli import UsageError

__all__ = ["register"]


def _planner_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--planner",
        default="safin",
        help="mpc, mpc-wait, nn, safin, safin-paper, lane-keep, feedback, rss, mobil, cbf, "
        "onnx:PATH, or "
        "safin:NAME (the supervisor over planner NAME); default: safin",
    )
    p.add_argument(
        "--assess",
        default="learned",
        choices=("learned", "aggressive", "oracle"),
        help="how SafIn assesses F (default: learned; aggressive = unconditional guarantee)",
    )


def _params_arg(p: argparse.ArgumentParser) -> None:
    """``--params JSON``: the world's constants, the keys of a scenario's ``params``."""
    p.add_argument(
        "--params",
        default=None,
        metavar="JSON",
        help="constants by name, the keys of a scenario file's params, e.g. "
        '\'{"latency": 0.2, "err_x": 0.5, "err_v": 0.5}\' (latency [s], a '
        "multiple of dt; err_x [m], err_v [m/s], err_a [m/s^2]: perception error "
        "bounds of L and F)",
    )


def _noise_arg(p: argparse.ArgumentParser, default: str = "uniform") -> None:
    """``--noise``: how the world's perception errors are drawn within the bounds."""
    p.add_argument(
        "--noise",
        choices=("none", "uniform", "bias", "adversarial"),
        default=default,
        help="perception errors within err_x/err_v/err_a: none, uniform (i.i.d. per "
        "step), bias (slowly varying), adversarial (the falsifier searches them; "
        f"elsewhere the optimistic corner); default {default} (no effect without "
        "error bounds)",
    )


def _out_path(value: str, force: bool = False, what: str = "--out") -> Path:
    """An output file path: not a directory, and not an earlier result unless force."""
    from safin.io import refuse_overwrite

    p = Path(value)
    if p.exists() and p.is_dir():
        raise UsageError(f"{value}: is a directory, expected a file path")
    refuse_overwrite(p, force=force, what=what)
    return p


def _out_dir(value: str, force: bool = False) -> Path:
    """An output directory of a command that cannot resume: empty unless force."""
    from safin.io import refuse_overwrite

    p = Path(value)
    if p.exists() and not p.is_dir():
        raise UsageError(f"--out: {p} exists and is not a directory")
    refuse_overwrite(p, force=force)
    return p


def _force_arg(p: argparse.ArgumentParser, what: str = "--out") -> None:
    p.add_argument(
        "--force",
        action="store_true",
        help=f"overwrite an earlier result at {what} (default: refuse)",
    )


def _weights_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--weights",
        metavar="DIR",
        action="append",
        default=None,
        help="folder of retrained weights (what `safin train` writes), searched "
        "before the shipped ones; repeatable, or comma-separated (default: "
        "$SAFIN_WEIGHTS, then the shipped weights)",
    )


# ----------------------------------------------------------------------- simulate


def _cmd_simulate(a: argparse.Namespace) -> int:
    from safin.experiments.check import parse_params_dict
    from safin.experiments.simulate import simulate_files

    if a.batch is None and a.scenario is None:
        raise UsageError("simulate: give SCENARIO.json or --batch SCENARIOS.jsonl")
    if a.batch is not None and a.scenario is not None:
        raise UsageError("simulate: give either SCENARIO.json or --batch, not both")
    out = _out_path(a.out, a.force) if a.out else None
    plot = _out_path(a.plot, a.force, "--plot") if a.plot else None
    summary = simulate_files(
        scenario=Path(a.scenario) if a.scenario else None,
        batch=Path(a.batch) if a.batch else None,
        planner=a.planner,
        assess=a.assess,
        out=out,
        plot=plot,
        params=parse_params_dict(a.params),
        noise=a.noise,
        seed=a.seed,
        strict_model=a.strict_model,
    )
    print(summary)
    return 0


def _add_simulate(sub: Any) -> None:
    p = sub.add_parser("simulate", help="run one scenario file (or a JSON-lines batch)")
    p.add_argument(
        "scenario", nargs="?", help="scenario JSON file (docs/formats.md §1)"
    )
    p.add_argument(
        "--batch", metavar="SCENARIOS.jsonl", help="one scenario object a line"
    )
    _planner_arg(p)
    p.add_argument(
        "--out",
        metavar="RESULT.json",
        help="write the result (JSON; JSON lines with --batch)",
    )
    p.add_argument(
        "--plot", metavar="FIG.png", help="draw the run (first scenario with --batch)"
    )
    _params_arg(p)
    _noise_arg(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the perception errors")
    p.add_argument(
        "--strict-model",
        action="store_true",
        help="refuse (exit 2) a replayed trajectory that leaves the worst-case model "
        "(L braking beyond a_x_d, F accelerating beyond a_x_f_a); default: a warning",
    )
    _force_arg(p, "--out and --plot")
    _weights_arg(p)
    p.set_defaults(handler=_cmd_simulate)


# ----------------------------------------------------------------------- reproduce


def _int_list(value: str) -> tuple[int, ...]:
    try:
        return tuple(int(v) for v in value.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {value!r}"
        ) from None


def _float_list(value: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in value.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {value!r}"
        ) from None


def _str_list(value: str) -> tuple[str, ...]:
    return tuple(v.strip() for v in value.split(",") if v.strip())


def _add_backend_args(p: argparse.ArgumentParser, what: str) -> None:
    """``--backend {local,ray}`` and ``--address`` (safin.experiments.backends)."""
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help=f"where {what} run: local processes or a Ray cluster (default: local)",
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address (default: start a local one)",
    )


def _positive_int(value: str) -> int:
    try:
        v = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a positive integer, got {value!r}"
        ) from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value!r}")
    return v


def _cmd_reproduce(a: argparse.Namespace) -> int:
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    # Table 1 resumes from its chunk files; the other parts cannot resume, so they
    # refuse to overwrite an earlier result (all of them are checked before any runs).
    if a.what in ("table2", "figures", "realworld"):
        _out_dir(a.out, a.force)
    elif a.what == "all":
        from safin.io import refuse_overwrite

        for part in ("table2", "figures", "realworld"):
            refuse_overwrite(out / part, force=a.force)
    if a.what == "table1":
        from safin.experiments.check import parse_params_dict
        from safin.experiments.table1 import DEFAULT_METHODS, Table1Config, run_table1

        cfg = Table1Config(
            n=a.n if a.n is not None else 200_000,
            seed=a.seed,
            classes=a.classes or (1, 2, 3, 4),
            methods=a.methods or DEFAULT_METHODS,
            a_y_evasion=a.a_y_evasion or (2.0,),
            chunk=a.chunk_size,
            jobs=a.jobs,
            params=tuple(sorted(parse_params_dict(a.params).items())),
            noise=a.noise,
        )
        run_table1(cfg, out, progress=not a.quiet, backend=a.backend, address=a.address)
        print(f"wrote {out / 'table1.csv'} and {out / 'table1.md'}")
        return 0
    if a.what == "robustness":
        from safin.experiments.robustness import RobustnessConfig, run_robustness

        rcfg = RobustnessConfig(
            n=a.n if a.n is not None else 200_000,
            seed=a.seed,
            classes=a.classes or (1, 2, 3, 4),
            latencies=a.latencies or (0.0, 0.1, 0.2, 0.3),
            errors=a.errors or (0.0, 0.25, 0.5, 1.0),
            noise=a.noise,
            jobs=a.jobs,
        )
        run_robustness(rcfg, out, progress=not a.quiet)
        print(f"wrote {out / 'robustness.csv'}, robustness.md and robustness.png")
        return 0
    if a.what == "realworld":
        from safin.experiments.realworld.evaluate import (
            REALWORLD_METHODS,
            reproduce_realworld,
        )
        from safin.experiments.realworld.modes import MODES

        if a.data is None:
            raise UsageError(
                "reproduce realworld: --data DIR is required (CommonRoad NGSIM files)"
            )
        modes = a.modes or MODES
        for mode in modes:
            if mode not in MODES:
                raise UsageError(
                    f"--modes: unknown mode {mode!r} (known: {', '.join(MODES)})"
                )
        for m in a.methods or ():
            if m not in REALWORLD_METHODS:
                raise UsageError(
                    f"--methods: unknown method {m!r} "
                    f"(known: {', '.join(REALWORLD_METHODS)})"
                )
        if a.variants < 1:
            raise UsageError(f"--variants: must be >= 1, got {a.variants}")
        meta = reproduce_realworld(
            Path(a.data),
            out,
            methods=a.methods or tuple(REALWORLD_METHODS),
            modes=modes,
            variants=a.variants,
            seed=a.seed,
            checker=a.checker,
            export=not a.no_export,
            progress=not a.quiet,
            slow_challenging=a.slow_challenging,
        )
        for s in meta["summary"]:
            agree = (
                f", checker agrees {s['agree']}/{s['checked']}" if s["checked"] else ""
            )
            print(
                f"{s['mode']} {s['label']}: {s['collisions']} collisions, "
                f"{s['successes']} successes in {s['runs']} runs{agree}"
            )
        print(f"wrote {out / 'realworld.csv'}, {out / 'realworld.md'} and figures")
        return 0
    if a.what == "ceiling":
        from safin.experiments.ceiling import CeilingConfig, run_ceiling

        ccfg = CeilingConfig(
            n=a.n if a.n is not None else 2000,
            seed=a.seed,
            classes=a.classes or (1, 2, 3, 4),
        )
        dirs = [Path(d) for d in a.table1.split(",")] if a.table1 else []
        for d in dirs:
            if not d.is_dir():
                raise UsageError(f"--table1: {d} is not a directory")
        run_ceiling(
            ccfg, out, table1_dirs=dirs, methods=a.methods or (), progress=not a.quiet
        )
        print(f"wrote {out / 'ceiling.json'} and {out / 'ceiling.md'}")
        return 0
    if a.what == "table2":
        from safin.experiments.table2 import run_table2

        rows = run_table2(
            out, n_eval=a.n if a.n is not None else 200_000, seed=2023 + a.seed
        )
        print(f"wrote {out / 'table2.csv'} and {out / 'table2.md'} ({len(rows)} rows)")
        return 0
    if a.what == "figures":
        from safin.experiments.figures import reproduce_figures

        summary = reproduce_figures(
            out,
            table1_dir=out.parent / "table1"
            if (out.parent / "table1").is_dir()
            else None,
            progress=not a.quiet,
        )
        for k, v in summary.items():
            print(
                f"{k}: collided={v['collided']} success={v['success']} final_y={v['final_y']:.2f}"
            )
        print(f"wrote figures to {out}")
        return 0
    from safin.experiments.report import reproduce_all

    if a.data is not None and not Path(a.data).is_dir():
        raise UsageError(f"--data: {a.data} is not a directory")
    path = reproduce_all(
        out,
        n=a.n if a.n is not None else 200_000,
        seed=a.seed,
        classes=a.classes or (1, 2, 3, 4),
        methods=a.methods,
        a_y_evasion=a.a_y_evasion or (2.0,),
        data=Path(a.data) if a.data else None,
        jobs=a.jobs,
        progress=not a.quiet,
        backend=a.backend,
        address=a.address,
    )
    print(f"wrote {path}")
    return 0


def _add_reproduce(sub: Any) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's tables and figures")
    p.add_argument(
        "what",
        choices=(
            "table1",
            "table2",
            "figures",
            "realworld",
            "ceiling",
            "robustness",
            "all",
        ),
    )
    p.add_argument(
        "--n",
        type=_positive_int,
        default=None,
        help="simulations per class (default: the paper's 200,000)",
    )
    p.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    p.add_argument(
        "--out", default="results", help="output directory (default: results)"
    )
    p.add_argument(
        "--classes",
        type=_int_list,
        default=None,
        help=(
            "e.g. 1,3 (default: the paper's four); 5 is class 4 with an own-lane "
            "leader that brakes"
        ),
    )
    p.add_argument(
        "--methods",
        type=_str_list,
        default=None,
        help="e.g. mpc,nn,safin (default: mpc,nn,nn-paper,safin,safin-paper,"
        "safin-aggressive,safin-oracle; also safin-nn-paper, safin-paper-nn-paper (the paper's "
        "7-input NN under the paper's rule), rss, mobil, cbf, feedback, lane-keep); "
        "ceiling: methods whose Table 1 successes count as solved",
    )
    p.add_argument(
        "--a-y-evasion",
        type=_float_list,
        default=None,
        help="evasion lateral limits to run SafIn under, e.g. 1,2 (default: 2)",
    )
    p.add_argument(
        "--chunk-size",
        type=_positive_int,
        default=10_000,
        help="table1: scenarios per unit of work and per simulated batch (divides "
        "10,000 or is a multiple of it; default 10,000). The scenarios do not depend "
        "on it; the batch size reaches the results only through the rounding of "
        "batched matrix products and, for the MPC, its solver's step-size "
        "adaptation, so rare MPC outcomes differ (README, 'MPC and chunk size')",
    )
    p.add_argument(
        "--jobs", type=int, default=0, help="worker processes (default: one per core)"
    )
    p.add_argument(
        "--data", default=None, help="realworld: directory of NGSIM/CommonRoad files"
    )
    p.add_argument(
        "--modes",
        type=_str_list,
        default=None,
        help="realworld: replay,reactive,challenging (default: all three)",
    )
    p.add_argument(
        "--variants",
        type=int,
        default=6,
        help="realworld: challenging variants per event (default 6)",
    )
    p.add_argument(
        "--checker",
        default=None,
        help="realworld: Python of the CommonRoad venv for the independent collision "
        "check (default: $SAFIN_COMMONROAD_PYTHON or .venv-commonroad/bin/python; "
        "'none' skips it)",
    )
    p.add_argument(
        "--no-export",
        action="store_true",
        help="realworld: no CommonRoad files (and so no independent check)",
    )
    p.add_argument(
        "--slow-challenging",
        action="store_true",
        help="realworld: run MPC in the challenging mode too",
    )
    p.add_argument(
        "--table1",
        default=None,
        help="ceiling: comma-separated Table 1 output directories (their chunk files)",
    )
    _add_backend_args(p, "chunks")
    _params_arg(p)
    _noise_arg(p)
    p.add_argument(
        "--latencies",
        type=_float_list,
        default=None,
        help="robustness: latencies τ [s] (default 0,0.1,0.2,0.3)",
    )
    p.add_argument(
        "--errors",
        type=_float_list,
        default=None,
        help="robustness: error bounds e, err_x = e [m] = err_v [m/s] "
        "(default 0,0.25,0.5,1)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite an earlier table2, figures or realworld result in --out "
        "(table1 always resumes from its chunk files)",
    )
    _weights_arg(p)
    p.set_defaults(handler=_cmd_reproduce)


# ----------------------------------------------------------------------- synthesize / train


def _cmd_synthesize(a: argparse.Namespace) -> int:
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out: {out} exists and is not a directory")
    if a.what == "planner-data":
        from safin.learning.synthesize import SynthConfig, synthesize_planner_data

        cfg = SynthConfig(
            n_sims=a.n_sims if a.n_sims is not None else 360_000,
            seed=a.seed if a.seed is not None else 1,
            shard_sims=a.shard_sims,
            planner=a.planner,
            jobs=a.jobs,
        )
        try:
            m = synthesize_planner_data(
                cfg, out, progress=not a.quiet, backend=a.backend, address=a.address
            )
        except ImportError:
            raise UsageError(
                "--backend ray: needs ray (pip install 'safin[ray]')"
            ) from None
        print(
            f"{out}: {m['rows']} rows in {len(m['shards'])} shards (complete={m['complete']})"
        )
        return 0
    from safin.learning.assessor_data import (
        AssessorDataConfig,
        synthesize_assessor_data,
    )

    _out_dir(a.out, a.force)  # assessor data are written in one go: no resume
    ranges = {k: getattr(a, k) for k in ("dp_range", "v_range") if getattr(a, k)}
    try:
        acfg = AssessorDataConfig(**ranges)
    except ValueError as exc:
        raise UsageError("--" + str(exc).replace("_", "-", 1)) from exc
    m = synthesize_assessor_data(
        out, n=a.n, seed=a.seed if a.seed is not None else 0, cfg=acfg
    )
    print(f"{out}: {m['rows']} rows in {len(m['shards'])} shards")
    return 0


def _add_synthesize(sub: Any) -> None:
    p = sub.add_parser(
        "synthesize", help="synthesize training data (MPC runs, IDM pairs)"
    )
    p.add_argument("what", choices=("planner-data", "assessor-data"))
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument(
        "--n-sims",
        type=_positive_int,
        default=None,
        help="planner-data: closed-loop simulations (default 360,000: 32.4 M rows; "
        "the paper's 36 M is 360,000 x 100 steps, and a run that collides is logged "
        "only up to its collision)",
    )
    p.add_argument(
        "--n",
        type=_positive_int,
        default=1_000_000,
        help="assessor-data: entries (default 1,000,000)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed (default: 1 for planner data, 0 for assessor data)",
    )
    p.add_argument(
        "--dp-range",
        type=_range,
        default=None,
        help="assessor-data: LO,HI of the gaps [m] (default 5,40, the range of docs/method.md §3.2; the "
        "shipped wide-range assessor: 0,120)",
    )
    p.add_argument(
        "--v-range",
        type=_range,
        default=None,
        help="assessor-data: LO,HI of the speeds [m/s] (default 20,40; wide: 0,50)",
    )
    p.add_argument(
        "--shard-sims",
        type=_positive_int,
        default=4000,
        help="planner-data: simulations per shard (multiple of 4)",
    )
    p.add_argument(
        "--planner", default="mpc", help="planner-data: the expert (default mpc)"
    )
    p.add_argument(
        "--jobs", type=int, default=0, help="worker processes (default: one per core)"
    )
    _add_backend_args(p, "planner-data: shards")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--force",
        action="store_true",
        help="assessor-data: overwrite an earlier result in --out (planner-data "
        "resumes a run with the same config and refuses another)",
    )
    p.set_defaults(handler=_cmd_synthesize)


def _cmd_train(a: argparse.Namespace) -> int:
    import dataclasses

    from safin.learning import train as tr

    data = Path(a.data)
    if not data.is_dir():
        raise UsageError(f"--data: {data} is not a directory")
    tr._torch()  # a missing PyTorch is reported before any data are read
    base = tr.PLANNER_TRAIN if a.what == "planners" else tr.ASSESSOR_TRAIN
    changes: dict[str, Any] = {"progress": not a.quiet}
    for name in (
        "epochs",
        "batch_size",
        "lr",
        "seed",
        "max_rows",
        "patience",
        "threads",
    ):
        v = getattr(a, name)
        if v is not None:
            changes[name] = v
    if a.hidden is not None:
        changes["hidden"] = tuple(a.hidden)
    cfg = dataclasses.replace(base, **changes)
    out = Path(a.out or f"runs/{a.what}")
    if a.what == "planners":
        heads = ("x", "y") if a.head == "both" else (a.head,)
        from safin.planners.neural import PLANNER_FEATURES, PLANNER_FEATURES_AL

        inputs = PLANNER_FEATURES if a.inputs == "paper" else PLANNER_FEATURES_AL
        meta = tr.train_planners(data, out, cfg, heads=heads, inputs=inputs)
    else:
        meta = tr.train_assessor(data, out, cfg, name=a.name or "assessor")
    print(
        f"wrote weights to {out}: {', '.join(sorted(meta)) if meta else 'stopped early'}"
    )
    return 0


def _add_train(sub: Any) -> None:
    p = sub.add_parser("train", help="train the planners or the assessor (needs torch)")
    p.add_argument("what", choices=("planners", "assessor"))
    p.add_argument(
        "--data", required=True, help="directory written by safin synthesize"
    )
    p.add_argument(
        "--out", default=None, help="output directory (default: runs/<what>)"
    )
    p.add_argument(
        "--hidden",
        type=_int_list,
        default=None,
        help="hidden layer widths, e.g. 32,32 (default: 64,64,64 / 64,64, docs/method.md §3)",
    )
    p.add_argument("--epochs", type=_positive_int, default=None)
    p.add_argument("--batch-size", type=_positive_int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--patience", type=_positive_int, default=None)
    p.add_argument("--max-rows", type=_positive_int, default=None)
    p.add_argument(
        "--head",
        choices=("x", "y", "both"),
        default="both",
        help="planners: train NN_x, NN_y or both (default both)",
    )
    p.add_argument(
        "--inputs",
        choices=("leader-accel", "paper"),
        default="leader-accel",
        help="planners: the paper's 7 inputs ('paper', files planner_{x,y}) or those "
        "and L's acceleration (default 'leader-accel', files planner_al_{x,y})",
    )
    p.add_argument(
        "--name",
        default=None,
        help="assessor: file stem of the weights (default 'assessor'; the shipped "
        "wide-range one is 'assessor_wide')",
    )
    p.add_argument("--threads", type=_positive_int, default=None, help="torch threads")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(handler=_cmd_train, out=None)


# ----------------------------------------------------------------------- falsify


def _range(value: str) -> tuple[float, float]:
    vals = _float_list(value)
    if len(vals) != 2:
        raise argparse.ArgumentTypeError(f"expected LO,HI, got {value!r}")
    return (vals[0], vals[1])


def _cmd_falsify(a: argparse.Namespace) -> int:
    from safin.experiments.check import parse_params_dict
    from safin.experiments.falsify import FalsifyConfig, falsify

    if a.realworld is not None:
        # Resumable: an earlier run's events are kept, not refused.
        out = Path(a.out)
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out: {out} exists and is not a directory")
        return _falsify_realworld(a, out)
    from safin.experiments.falsify import CHECKPOINT

    ckpt = Path(a.out) / CHECKPOINT
    if a.force and ckpt.exists():
        ckpt.unlink()
    if ckpt.exists():  # a stopped run: resume it (falsify checks the config)
        out = Path(a.out)
        print(f"resuming the search in {out} from its checkpoint", file=sys.stderr)
    else:
        out = _out_dir(a.out, a.force)
    cfg = FalsifyConfig(
        planner=a.planner,
        assess=a.assess,
        budget=a.budget,
        cls=a.cls,
        dp=a.dp,
        dp_f=a.dp_f,
        v=a.v,
        segments=a.segments or 10,
        population=a.population,
        objective=a.objective,
        top_k=a.top_k,
        seed=a.seed,
        a_y_evasion=a.a_y_evasion,
        params=tuple(sorted(parse_params_dict(a.params).items())),
        noise=a.noise,
        error_segments=a.error_segments,
        with_p=a.with_p,
        p_gap=a.p_gap,
    )
    s = falsify(cfg, out, progress=not a.quiet)
    print(
        f"{s['simulations']} simulations: {s['collisions_found']} collisions, "
        f"{s['occupancy_violations_found']} occupancy violations; closest approach "
        f"{s['closest_geometric_margin_m']:.3f} m (geometric), "
        f"{s['closest_occupancy_margin_m']:.3f} m (occupancy); worst scenarios in {out}"
    )
    return 0


def _falsify_realworld(a: argparse.Namespace, out: Path) -> int:
    from safin.experiments.realworld.falsify import (
        RealworldFalsifyConfig,
        falsify_realworld,
    )

    data = Path(a.realworld)
    if not data.is_dir():
        raise UsageError(f"--realworld: {data} is not a directory")
    cfg = RealworldFalsifyConfig(
        planner=a.planner,
        assess=a.assess,
        budget=a.budget,
        segments=a.segments or 5,
        perturbation=a.perturbation,
        population=a.population,
        seed=a.seed,
        others=a.others,
        follower=a.follower,
    )
    s = falsify_realworld(data, cfg, out, progress=not a.quiet)
    print(
        f"{s['simulations']} simulations around {len(s['events'])} recorded lane "
        f"changes: {s['collisions_found']} collisions "
        f"({s['at_fault_collisions']} at fault, {s['events_with_collisions']} events); "
        f"closest approach "
        f"{s['closest_margin_m']:.3f} m; worst runs in {out}"
    )
    return 0


def _add_falsify(sub: Any) -> None:
    p = sub.add_parser("falsify", help="search for collisions with CMA-ES")
    _planner_arg(p)
    p.add_argument(
        "--budget",
        type=_positive_int,
        default=100_000,
        help="simulations (default 100,000)",
    )
    p.add_argument(
        "--out", required=True, help="output directory (worst scenarios, summary.json)"
    )
    p.add_argument(
        "--class",
        dest="cls",
        type=int,
        default=1,
        help="Table 1 class bounding the initial state",
    )
    p.add_argument(
        "--dp", type=_range, default=None, help="initial L-E distance range LO,HI [m]"
    )
    p.add_argument(
        "--dp-f", type=_range, default=None, help="initial E-F distance range LO,HI [m]"
    )
    p.add_argument(
        "--v", type=_range, default=None, help="initial speed range LO,HI [m/s]"
    )
    p.add_argument(
        "--segments",
        type=_positive_int,
        default=None,
        help="acceleration segments of L and F (default 10; 5 with --realworld)",
    )
    p.add_argument(
        "--realworld",
        default=None,
        metavar="DIR",
        help="search around the recorded lane changes of the CommonRoad files in DIR: "
        "bounded perturbations of L's and F's recorded accelerations",
    )
    p.add_argument(
        "--perturbation",
        type=float,
        default=2.0,
        help="--realworld: bound of the acceleration perturbations [m/s^2] (default 2)",
    )
    p.add_argument(
        "--others",
        choices=("replay", "reactive"),
        default="replay",
        help="--realworld: how the vehicles other than L and F drive: their "
        "recordings (default; non-reactive) or their fitted IDM (reactive agents)",
    )
    p.add_argument(
        "--follower",
        choices=("recorded", "reactive"),
        default="recorded",
        help="--realworld: how F drives: its recorded acceleration plus the "
        "perturbation (default; never reacts to E) or its fitted IDM, E included "
        "once E is ahead in its lane, plus the perturbation (reacts, imperfectly)",
    )
    p.add_argument(
        "--population",
        type=_positive_int,
        default=256,
        help="initial CMA-ES population",
    )
    p.add_argument(
        "--objective", choices=("geometric", "occupancy"), default="geometric"
    )
    p.add_argument(
        "--top-k", type=_positive_int, default=5, help="worst scenarios to write"
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--a-y-evasion", type=float, default=2.0)
    _params_arg(p)
    _noise_arg(p, default="adversarial")
    p.add_argument(
        "--error-segments",
        type=_positive_int,
        default=2,
        help="adversarial noise: piecewise-constant segments of the searched errors",
    )
    p.add_argument(
        "--with-p",
        action="store_true",
        help="add an own-lane leader P (initial state and accelerations searched)",
    )
    p.add_argument(
        "--p-gap",
        type=float,
        default=30.0,
        help="largest initial P gap above the smallest P-safe one [m] (default 30)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _force_arg(p)
    _weights_arg(p)
    p.set_defaults(handler=_cmd_falsify)


# ----------------------------------------------------------------------- check / verify


def _cmd_check(a: argparse.Namespace) -> int:
    from safin.experiments.check import check_file

    out = _out_path(a.out, a.force)
    r = check_file(Path(a.states), a.mode, out, a.params)
    print(
        f"{r['states']} states, {r['safe']} with a safe evasion ({a.mode} F); wrote {out}"
    )
    return 0


def _add_check(sub: Any) -> None:
    p = sub.add_parser("check", help="safe-evasion verdict for each logged state")
    p.add_argument(
        "states",
        metavar="STATES.csv",
        help="columns x,y,vx,vy,xl,vxl,xf,vxf [m, m/s] (optional xp,vxp: an own-lane "
        "leader): CSV, or Parquet (.parquet)",
    )
    p.add_argument("--mode", required=True, choices=("aggressive", "cautious"))
    p.add_argument(
        "--out",
        required=True,
        metavar="OUT.csv",
        help="the states with safe, t_yf, t2, margin; the format follows the "
        "extension: .csv, .parquet, .jsonl (JSON lines)",
    )
    _params_arg(p)
    _force_arg(p)
    p.set_defaults(handler=_cmd_check)


def _cmd_verify(a: argparse.Namespace) -> int:
    from safin.experiments.check import parse_params
    from safin.safety.verify import format_table, verify

    phys = parse_params(a.params)
    if phys.exact_world:
        table = verify(a.n, a.seed, phys, with_p=a.with_p, progress=not a.quiet)
    else:
        from safin.safety.verify_robust import verify_robust

        table = verify_robust(
            a.n, a.seed, phys, with_p=a.with_p, jobs=a.jobs, progress=not a.quiet
        )
    print(format_table(table))
    bad = sum(r.false_safe for r in table.rows if r.analysis in ("exact", "robust"))
    return 1 if bad else 0


def _add_verify(sub: Any) -> None:
    p = sub.add_parser(
        "verify", help="check the safe-evasion analysis against brute force"
    )
    p.add_argument(
        "--n", type=_positive_int, default=20_000, help="random states per mode"
    )
    p.add_argument("--seed", type=int, default=0)
    _params_arg(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--with-p",
        action="store_true",
        help="every state also has an own-lane leader P ahead of E in its lane",
    )
    p.add_argument(
        "--jobs",
        type=_positive_int,
        default=os.cpu_count() or 1,
        help="worker processes of the brute force with latency or errors (default: "
        "one per core; the result does not depend on it)",
    )
    p.set_defaults(handler=_cmd_verify)


# ----------------------------------------------------------------------- export


def _cmd_export(a: argparse.Namespace) -> int:
    try:
        from safin.learning.export_onnx import export_onnx
    except ImportError:
        raise UsageError(
            "export onnx: needs the onnx package (pip install 'safin[onnx]')"
        ) from None
    from safin.planners.neural import shipped_planner

    out = _out_path(a.out, a.force, "OUT.onnx")
    planner = shipped_planner("paper" if a.planner == "nn-paper" else "leader-accel")
    try:
        path = export_onnx(out, planner)
    except ImportError:
        raise UsageError(
            "export onnx: needs the onnx package (pip install 'safin[onnx]')"
        ) from None
    n = len(planner.inputs)
    print(f"wrote {path} (input 'features' (B,{n}) float32, output 'actions' (B,2))")
    return 0


def _add_export(sub: Any) -> None:
    p = sub.add_parser("export", help="export the shipped planners (ONNX)")
    p.add_argument("format", choices=("onnx",))
    p.add_argument("out", metavar="OUT.onnx")
    p.add_argument(
        "--planner",
        choices=("nn", "nn-paper"),
        default="nn",
        help="which shipped planners: nn (8 inputs, with a_xl; default) or nn-paper",
    )
    _force_arg(p, "OUT.onnx")
    _weights_arg(p)
    p.set_defaults(handler=_cmd_export)


# ----------------------------------------------------------------------- cosim


def _cmd_cosim(a: argparse.Namespace) -> int:
    from safin.experiments.cosim import cosim_main
    from safin.integrations.sumo import SumoError, sumo_available

    if not sumo_available():
        raise UsageError(
            "cosim sumo: Eclipse SUMO is not installed (pip install 'safin[sumo]')"
        )
    if a.n <= 0:
        raise UsageError(f"--n: expected a positive integer, got {a.n}")
    if getattr(a, "out", None):
        _out_dir(a.out, a.force)
    try:
        return cosim_main(a)
    except SumoError as e:
        raise UsageError(f"cosim sumo: {e}") from None


def _add_cosim(sub: Any) -> None:
    from safin.experiments.cosim import add_cosim_arguments

    p = sub.add_parser("cosim", help="co-simulation with other traffic simulators")
    inner = p.add_subparsers(
        dest="engine", metavar="ENGINE", required=True, parser_class=type(p)
    )
    q = inner.add_parser("sumo", help="episodes in Eclipse SUMO traffic")
    add_cosim_arguments(q)
    _params_arg(q)
    _noise_arg(q)
    _force_arg(q)
    _weights_arg(q)
    q.set_defaults(handler=_cmd_cosim)


def register(sub: Any) -> None:
    """Add every sub-command to the ``safin`` parser."""
    _add_simulate(sub)
    _add_reproduce(sub)
    _add_synthesize(sub)
    _add_train(sub)
    _add_falsify(sub)
    _add_check(sub)
    _add_verify(sub)
    _add_export(sub)
    _add_cosim(sub)
