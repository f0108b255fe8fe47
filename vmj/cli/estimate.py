"""``vmj estimate``: reference vs LLS / IRLS Jacobians for every query."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer

from vmj.cli._choices import Init, Scale
from vmj.cli._common import (
    OptionError,
    command,
    emit_json,
    info,
    kernel_note,
    parse_ints,
    progress_bar,
    split_list,
    stderr,
)
from vmj.cli._options import (
    BackendOption,
    JsonOption,
    MaxIter,
    MethodList,
    ModelOption,
    OptionalKList,
    Quiet,
    Tol,
)
from vmj.estimation.options import EstimateOptions
from vmj.estimation.params import WEIGHTINGS

if TYPE_CHECKING:
    Weighting = str
else:
    Weighting = Literal[WEIGHTINGS]

__all__ = ["app", "estimate_command"]

app = typer.Typer()

#: the library's defaults (EstimateOptions imports nothing heavy)
_D = EstimateOptions()

#: library parameter -> option, where the option is not ``--name``
_OPTIONS = {"method": "--estimator", "methods": "--estimator", "ks": "--k"}


_Output = Annotated[Path, typer.Option("-o", "--output", help="Results file (Parquet, long form).")]
_Memory = Annotated[
    Path | None, typer.Argument(help="Visual-motor memory (Parquet).", show_default=False)
]
_Queries = Annotated[
    Path | None,
    typer.Option("--queries", help="Query points (Parquet); J_i_j columns make them scored."),
]
_Online = Annotated[
    Path | None,
    typer.Option(
        "--online",
        help="Instead of MEMORY and --queries: a trajectory (Parquet rows in time order) the "
        "online sources of vmj servo (--estimator kf,mckf,...) run along; rows with J_i_j "
        "columns are scored.",
    ),
]


@command(
    app,
    "estimate",
    options=_OPTIONS,
    inputs=("memory", "queries", "online"),
    outputs=("output",),
)
def estimate_command(
    output: _Output,
    memory: _Memory = None,
    queries: _Queries = None,
    online: _Online = None,
    estimator: MethodList = ",".join(_D.methods),
    k: OptionalKList = None,
    radius: Annotated[
        float | None,
        typer.Option("--radius", help="Use the open ball B_r of eq. (5) instead of K nearest."),
    ] = _D.radius,
    tol: Tol = _D.tol,
    max_iter: MaxIter = _D.max_iter,
    init: Annotated[
        Init,
        typer.Option(
            help="Initial weights: eq. (8) (centred, literal), ones, or ransac (a "
            "high-breakdown start from random minimal subsets, seeded by --seed)."
        ),
    ] = _D.init,
    scale: Annotated[
        Scale,
        typer.Option(
            help="Scale: fixed (paper, eq. 7 once) or residual (MAD of residuals each iteration)."
        ),
    ] = _D.scale,
    backend: BackendOption = _D.backend,
    weighting: Annotated[
        Weighting,
        typer.Option(
            help="IRLS weights: one per neighbour (pair, the paper), per (neighbour, marker) "
            "or per (neighbour, feature); irls-* only, lls ignores it."
        ),
    ] = _D.weighting,
    seed: Annotated[
        int, typer.Option(help="Seed of the random subsets of --init ransac.")
    ] = _D.seed,
    model: ModelOption = _D.model,
    save_jacobians: Annotated[
        bool, typer.Option("--save-jacobians", help="Also write every J_hat as J_i_j columns.")
    ] = False,
    quiet: Quiet = False,
    json_out: JsonOption = False,
) -> None:
    """Estimate the Jacobian at every query with every estimator and K; score against J_ref.

    Without --k and --radius, K is 100,200.  --k auto chooses K per estimator on the memory
    by cross-validation (the k column then holds the K chosen), --model auto the model too.
    """
    from vmj.data import io
    from vmj.estimation.batch import memory_corruption, run, summary

    if online is not None or memory is None or queries is None:
        _online(online, memory, queries, estimator, output, save_jacobians, json_out, quiet)
        return
    ks, k_auto = _parse_k(k, radius)
    opts = EstimateOptions(
        k_auto=k_auto,
        methods=tuple(split_list(estimator, "--estimator", unique=True)),
        ks=ks,
        radius=radius,
        tol=tol,
        max_iter=max_iter,
        init=init,
        scale=scale,
        backend=backend,
        weighting=weighting,
        seed=seed,
        model=model,
    )
    io.check_writable(output)
    mem = io.read_table(memory, kind="visual-motor memory")
    qry = io.read_table(queries, kind="query")
    mem_q, mem_s, q_c, s_c = mem.q, mem.s, qry.q, qry.s
    io.check_finite(mem_s, f"{memory}: feature columns s_*")
    io.check_finite(s_c, f"{queries}: feature columns s_*")
    J_ref = qry.jacobians() if qry.has_reference else None
    t0 = time.perf_counter()
    total = len(opts.methods) * max(len(ks), 1) * q_c.shape[0]
    if any(m != "lls" for m in opts.methods):  # every start runs on both backends
        kernel_note(opts.backend, q_c.shape[0] * max(ks or _D.ks), quiet=quiet)  # ~ the widest K
    with progress_bar("estimate", total, enabled=not quiet and total >= 20_000) as advance:
        res = run(opts, mem_q, mem_s, q_c, s_c, J_ref, progress=advance)
    dt = time.perf_counter() - t0
    step = _step(opts, J_ref is not None, memory, queries, mem.provenance)
    if res.k_choice is not None:
        step["k_auto"] = res.k_choice
    corruption = memory_corruption(mem.provenance)
    columns = res.columns(save_jacobians, corruption)
    io.write_table(output, columns, io.provenance(step, [qry.provenance]))
    rows = summary(res)
    if json_out:
        emit_json(_json_doc(output, res.k_choice, rows, corruption, mem_q, mem_s, q_c, J_ref))
    if not quiet:
        _print_summary(rows, J_ref is not None)
        info(
            f"wrote {output}: {len(res.method)} rows ({q_c.shape[0]} queries, "
            f"P={mem_q.shape[0]}, N={mem_q.shape[1]}, M={mem_s.shape[1]}); {dt:.2f} s"
        )


def _online(
    online: Path | None,
    memory: Path | None,
    queries: Path | None,
    estimator: str,
    output: Path,
    save_jacobians: bool,
    json_out: bool,
    quiet: bool,
) -> None:
    """``--online TRAJECTORY``: the online sources along its rows, scored where it has J."""
    from vmj.data import io
    from vmj.estimation.batch import summary
    from vmj.servo.offline import run_online

    if online is None or memory is not None or queries is not None:
        raise OptionError("give MEMORY and --queries, or --online TRAJECTORY (not both)")
    io.check_writable(output)
    traj = io.read_table(online, kind="trajectory")
    io.check_finite(traj.s, f"{online}: feature columns s_*")
    J_ref = traj.jacobians() if traj.has_reference else None
    names = tuple(split_list(estimator, "--estimator", unique=True))
    t0 = time.perf_counter()
    res = run_online(names, traj.q, traj.s, J_ref)
    step = {
        "step": "estimate",
        "online": True,
        "estimators": list(names),
        "scored": J_ref is not None,
        "inputs": {"trajectory": {"path": str(online), "hash": io.file_hash(online)}},
    }
    io.write_table(output, res.columns(save_jacobians), io.provenance(step, [traj.provenance]))
    rows = summary(res)
    if json_out:
        emit_json({"output": str(output), "trajectory_rows": int(traj.q.shape[0]),
                   "scored": J_ref is not None, "summary": rows})  # fmt: skip
    if not quiet:
        _print_summary(rows, J_ref is not None)
        info(f"wrote {output}: {len(res.method)} rows; {time.perf_counter() - t0:.2f} s")


def _json_doc(
    output: Path,
    k_choice: Any,
    rows: list[dict[str, Any]],
    corruption: Any,
    mem_q: Any,
    mem_s: Any,
    q_c: Any,
    J_ref: Any,
) -> dict[str, Any]:
    """The ``--json`` document: the output, the sizes, the corruption, the summary rows."""
    return {
        "output": str(output),
        "rows": sum(r["queries"] for r in rows),
        "queries": int(q_c.shape[0]),
        "memory": {
            "pairs": int(mem_q.shape[0]),
            "joints": int(mem_q.shape[1]),
            "features": int(mem_s.shape[1]),
        },
        "scored": J_ref is not None,
        "corruption": vars(corruption),
        "k_auto": k_choice,
        "summary": rows,
    }


def _parse_k(k: str | None, radius: float | None) -> tuple[tuple[int, ...], bool]:
    """``--k``: a comma list of K, or ``auto`` (alone); without it the default K, unless a
    radius replaces the K nearest."""
    if k is not None and k.strip() == "auto":
        return (), True
    if k is not None and "auto" in [i.strip() for i in k.split(",")]:
        raise OptionError(f"--k: auto stands alone (one K per estimator), got {k!r}")
    if k is not None:
        return parse_ints(k, "--k"), False
    return (() if radius is not None else _D.ks), False


def _step(
    opts: EstimateOptions, scored: bool, memory: Path, queries: Path, mem_provenance: Any
) -> dict[str, Any]:
    """The provenance step of ``vmj estimate``."""
    from vmj.data import io

    memory_input = {"path": str(memory), "hash": io.file_hash(memory)}
    return {
        "step": "estimate",
        "options": opts.to_dict(),
        "scored": scored,
        "inputs": {
            "memory": memory_input | {"provenance": mem_provenance},
            "queries": {"path": str(queries), "hash": io.file_hash(queries)},
        },
    }


def _print_summary(rows: list[dict[str, Any]], scored: bool) -> None:
    from rich import box
    from rich.table import Table

    what = (
        " error ||J_hat - J_ref||_F (px/rad), rel(ative), worst (direction)"
        if scored
        else " (no reference: not scored)"
    )
    t = Table(title="Jacobian estimation" + what, box=box.SIMPLE_HEAD, pad_edge=False)
    t.add_column("estimator", no_wrap=True)
    if rows and "model" in rows[0]:
        t.add_column("model", no_wrap=True)
    t.add_column("K" if rows and rows[0]["k"] != -1 else "radius", justify="right", no_wrap=True)
    if scored:
        t.add_column("mean error", justify="right", no_wrap=True)
        t.add_column("median", justify="right", no_wrap=True)
        t.add_column("rel", justify="right", no_wrap=True)
        t.add_column("worst", justify="right", no_wrap=True)
    t.add_column("conv.", justify="right", no_wrap=True)
    t.add_column("iter", justify="right", no_wrap=True)
    t.add_column("not ok", justify="right", no_wrap=True)
    for r in rows:
        cells = [str(r["estimator"])] + ([str(r["model"])] if "model" in r else [])
        cells += [str(r["k"]) if r["k"] != -1 else "B_r"]
        if scored:
            cells += [f"{r['mean_error']:.2f}", f"{r['median_error']:.2f}"]
            cells += [f"{r['mean_rel_error']:.2%}", f"{r['mean_worst_direction_error']:.2%}"]
        cells += [f"{r['converged']:.0%}", f"{r['median_iterations']:.0f}", str(r["not_ok"])]
        t.add_row(*cells)
    stderr.print(t)
