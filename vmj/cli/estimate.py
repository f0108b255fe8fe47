"""``vmj estimate``: reference vs LLS / IRLS Jacobians for every query."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from vmj.cli._common import handle_errors, info, parse_ints, progress_bar, stderr


def estimate_command(
    memory: Annotated[Path, typer.Argument(help="Visual-motor memory (Parquet).")],
    queries: Annotated[Path, typer.Option("--queries", help="Query points (Parquet); J_i_j columns make them scored.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Results file (Parquet, long form).")],
    estimator: Annotated[str, typer.Option("--estimator", help="Comma list: lls, irls-ls, irls-l1, irls-huber, irls-bw, irls-gm, irls-cauchy.")] = "lls,irls-gm,irls-bw",
    k: Annotated[str | None, typer.Option("--k", help="Neighbour counts, comma list (default 100,200).")] = None,
    radius: Annotated[float | None, typer.Option("--radius", help="Use the open ball B_r of eq. (5) instead of K nearest.")] = None,
    tol: Annotated[float, typer.Option(help="IRLS stops when ||dJ||_F <= tol ||J||_F.")] = 1e-6,
    max_iter: Annotated[int, typer.Option(help="IRLS iteration cap.")] = 100,
    init: Annotated[str, typer.Option(help="Initial weights, eq. (8): centred (default), literal, ones.")] = "centred",
    scale: Annotated[str, typer.Option(help="Scale: fixed (paper, eq. 7 once) or residual (MAD of residuals each iteration).")] = "fixed",
    backend: Annotated[str, typer.Option(help="IRLS kernel: auto, numpy, numba.")] = "auto",
    save_jacobians: Annotated[bool, typer.Option("--save-jacobians", help="Also write every J_hat as J_i_j columns.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Estimate the Jacobian at every query with every estimator and K; score against J_ref."""
    from vmj.data import io
    from vmj.errors import VmjError
    from vmj.estimation.batch import EstimateOptions, run, summary
    from vmj.estimation.estimator import parse_methods

    methods = tuple(parse_methods(estimator))
    if radius is not None and k is not None:
        raise VmjError("give either --k or --radius, not both")
    ks = tuple(parse_ints(k or "100,200", "--k")) if radius is None else ()
    opts = EstimateOptions(methods=methods, ks=ks, radius=radius, tol=tol, max_iter=max_iter, init=init, scale=scale, backend=backend)
    io.check_writable(output)
    mem = io.read_table(memory, kind="visual-motor memory")
    qry = io.read_table(queries, kind="query")
    mem_q, mem_s = mem.q, mem.s
    io.check_finite(mem_s, f"{memory}: feature columns s_*")
    q_c, s_c = qry.q, qry.s
    io.check_finite(s_c, f"{queries}: feature columns s_*")
    J_ref = qry.jacobians() if qry.has_reference else None
    t0 = time.perf_counter()
    total = len(methods) * max(len(ks), 1) * q_c.shape[0]
    with progress_bar("estimate", total, enabled=not quiet and total >= 20_000) as advance:
        res = run(opts, mem_q, mem_s, q_c, s_c, J_ref, progress=advance)
    dt = time.perf_counter() - t0
    step = {
        "step": "estimate",
        "options": opts.to_dict(),
        "scored": J_ref is not None,
        "inputs": {
            "memory": {"path": str(memory), "hash": io.file_hash(memory), "provenance": mem.provenance},
            "queries": {"path": str(queries), "hash": io.file_hash(queries)},
        },
    }
    io.write_table(output, res.columns(save_jacobians), io.provenance(step, [qry.provenance]))
    if not quiet:
        _print_summary(summary(res), J_ref is not None)
        info(f"wrote {output}: {len(res.method)} rows ({q_c.shape[0]} queries, P={mem_q.shape[0]}, N={mem_q.shape[1]}, M={mem_s.shape[1]}); {dt:.2f} s")


def _print_summary(rows: list[dict[str, object]], scored: bool) -> None:
    from rich.table import Table

    t = Table(title="Jacobian estimation" + (" error ||J_hat - J_ref||_F" if scored else " (no reference: not scored)"))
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
        cells += [f"{float(r['converged']):.1%}", f"{float(r['median_iterations']):.0f}", str(r["not_ok"])]  # type: ignore[arg-type]
        t.add_row(*cells)
    stderr.print(t)


def register(app: typer.Typer) -> None:
    app.command("estimate")(handle_errors(estimate_command))



