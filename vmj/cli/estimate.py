"""``vmj estimate``: reference vs LLS / IRLS Jacobians for every query."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from vmj.cli._choices import Init, Scale
from vmj.cli._common import command, info, parse_ints, progress_bar, split_list, stderr
from vmj.cli._options import BackendOption, MaxIter, MethodList, OptionalKList, Quiet, Tol
from vmj.estimation.options import EstimateOptions

__all__ = ["app", "estimate_command"]

app = typer.Typer()

#: the library's defaults (EstimateOptions imports nothing heavy)
_D = EstimateOptions()

#: library parameter -> option, where the option is not ``--name``
_OPTIONS = {"method": "--estimator", "methods": "--estimator", "ks": "--k"}


@command(app, "estimate", options=_OPTIONS)
def estimate_command(
    memory: Annotated[Path, typer.Argument(help="Visual-motor memory (Parquet).")],
    queries: Annotated[
        Path,
        typer.Option("--queries", help="Query points (Parquet); J_i_j columns make them scored."),
    ],
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Results file (Parquet, long form).")
    ],
    estimator: MethodList = ",".join(_D.methods),
    k: OptionalKList = None,
    radius: Annotated[
        float | None,
        typer.Option("--radius", help="Use the open ball B_r of eq. (5) instead of K nearest."),
    ] = _D.radius,
    tol: Tol = _D.tol,
    max_iter: MaxIter = _D.max_iter,
    init: Annotated[Init, typer.Option(help="Initial weights of eq. (8).")] = _D.init,
    scale: Annotated[
        Scale,
        typer.Option(
            help="Scale: fixed (paper, eq. 7 once) or residual (MAD of residuals each iteration)."
        ),
    ] = _D.scale,
    backend: BackendOption = _D.backend,
    save_jacobians: Annotated[
        bool, typer.Option("--save-jacobians", help="Also write every J_hat as J_i_j columns.")
    ] = False,
    quiet: Quiet = False,
) -> None:
    """Estimate the Jacobian at every query with every estimator and K; score against J_ref.

    Without --k and --radius, K is 100,200.
    """
    from vmj.data import io
    from vmj.estimation.batch import run, summary

    # without --k: the default K, unless a radius replaces the K nearest
    ks = parse_ints(k, "--k") if k is not None else (() if radius is not None else _D.ks)
    opts = EstimateOptions(
        methods=tuple(split_list(estimator, "--estimator", unique=True)),
        ks=ks,
        radius=radius,
        tol=tol,
        max_iter=max_iter,
        init=init,
        scale=scale,
        backend=backend,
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
    with progress_bar("estimate", total, enabled=not quiet and total >= 20_000) as advance:
        res = run(opts, mem_q, mem_s, q_c, s_c, J_ref, progress=advance)
    dt = time.perf_counter() - t0
    step = {
        "step": "estimate",
        "options": opts.to_dict(),
        "scored": J_ref is not None,
        "inputs": {
            "memory": {
                "path": str(memory),
                "hash": io.file_hash(memory),
                "provenance": mem.provenance,
            },
            "queries": {"path": str(queries), "hash": io.file_hash(queries)},
        },
    }
    io.write_table(output, res.columns(save_jacobians), io.provenance(step, [qry.provenance]))
    if not quiet:
        _print_summary(summary(res), J_ref is not None)
        info(
            f"wrote {output}: {len(res.method)} rows ({q_c.shape[0]} queries, "
            f"P={mem_q.shape[0]}, N={mem_q.shape[1]}, M={mem_s.shape[1]}); {dt:.2f} s"
        )


def _print_summary(rows: list[dict[str, Any]], scored: bool) -> None:
    from rich.table import Table

    what = " error ||J_hat - J_ref||_F" if scored else " (no reference: not scored)"
    t = Table(title="Jacobian estimation" + what)
    t.add_column("estimator")
    t.add_column("K" if rows and rows[0]["k"] != -1 else "radius", justify="right")
    if scored:
        t.add_column("mean error", justify="right")
        t.add_column("median error", justify="right")
    t.add_column("converged", justify="right")
    t.add_column("median iter", justify="right")
    t.add_column("not ok", justify="right")
    for r in rows:
        cells = [str(r["estimator"]), str(r["k"]) if r["k"] != -1 else "B_r"]
        if scored:
            cells += [f"{r['mean_error']:.2f}", f"{r['median_error']:.2f}"]
        cells += [f"{r['converged']:.1%}", f"{r['median_iterations']:.0f}", str(r["not_ok"])]
        t.add_row(*cells)
    stderr.print(t)
