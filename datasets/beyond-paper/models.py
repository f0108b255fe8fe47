"""The local-model study: models x K x outlier kinds x fractions, over seeds (docs fragment).

    python datasets/beyond-paper/models.py --out out/beyond-paper-models --docs docs

Per seed ``s`` (1..SEEDS): a memory of P = 2000 uniform babbling pairs with 1 px noise
(seed ``s``), QUERIES queries with 1 px noise and exact J (seed ``s + 100``), corruptions of
one marker a row (seed ``s + 7``).  IRLS-GM on the neighbours of each query for every
model and K (cubic at K = 400 only: it costs 10x quadratic), and ``model=auto, k=auto``
through ``vmj.estimation.batch.run`` (what ``vmj estimate --model auto --k auto`` runs).
Writes ``<docs>/beyond-paper-models.md`` and ``<docs>/figures/beyond-models-k.png``; with
``--servo`` the two ``vmj servo-stats`` tables the recipe made are quoted.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from vmj.data import io
from vmj.data.outliers import KINDS, corrupt_fraction
from vmj.estimation.batch import run as estimate
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import differences, resolve, run
from vmj.estimation.metrics import frobenius_error, worst_direction_error
from vmj.estimation.options import EstimateOptions
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import default_scene

KS = (50, 100, 200, 400, 800)
MODELS = ("linear", "affine", "quadratic", "cubic")
CONDITIONS = [("noise-free", 0.0), ("clean", 0.0), ("occlusion", 0.3), ("occlusion", 0.5),
              ("mistracking", 0.3), ("mistracking", 0.5)]  # fmt: skip
T95 = {10: 2.262, 5: 2.776, 3: 4.303, 2: 12.706}


def _ks(model: str) -> tuple[int, ...]:
    return (400,) if model == "cubic" else KS


def cond_name(kind: str, frac: float) -> str:
    return kind if kind in ("clean", "noise-free") else f"{frac:.0%} {kind}"


def study(seeds: int, n_q: int) -> tuple[dict[tuple[str, str, int], list[float]], dict[str, Any]]:
    scene = default_scene()
    errs: dict[tuple[str, str, int], list[float]] = {}
    auto: dict[str, Any] = {}
    for seed in range(1, seeds + 1):
        data = {}
        for noise in (0.0, 1.0):  # the noise-free memory and queries, and Fig. 5's 1 px
            mem = collect(scene, CollectOptions(n=2000, seed=seed, noise_px=noise))
            qry = collect(scene, CollectOptions(n=n_q, seed=seed + 100, noise_px=noise,
                                                reference="exact"))  # fmt: skip
            est = LocalJacobianEstimator(k=max(KS)).fit(mem["q"], mem["s"])
            data[noise] = mem, qry, est.neighbours(qry["q"])[0]
        for kind, frac in CONDITIONS:
            c = cond_name(kind, frac)
            mem, qry, idx = data[0.0 if kind == "noise-free" else 1.0]
            S = mem["s"]
            if kind not in ("clean", "noise-free"):
                rng = np.random.default_rng(seed + 7)
                S = corrupt_fraction(S, mem["visible"], frac, KINDS[kind], rng).s
            dQ, dS = differences(qry["q"], qry["s"], mem["q"][idx], S[idx])
            for model in MODELS:
                cfg = resolve("gm", model=model, backend="numba")
                for k in _ks(model):
                    J = run(cfg, dQ[:, :k], dS[:, :k]).J
                    errs.setdefault((c, model, k), []).append(_err(J, qry["J"]))
                    if kind == "clean":
                        w = float(np.nanmean(worst_direction_error(J, qry["J"])))
                        errs.setdefault(("worst", model, k), []).append(w)
            opts = EstimateOptions(methods=("irls-gm",), ks=(), k_auto=True, model="auto")
            res = estimate(opts, mem["q"], S, qry["q"], qry["s"])
            assert res.k_choice is not None
            ch = res.k_choice["irls-gm"]
            errs.setdefault((c, "auto", 0), []).append(_err(res.fit.J, qry["J"]))
            auto.setdefault(c, []).append(f"{ch['model']}:{ch['k']}")
            if kind == "clean":
                w = float(np.nanmean(worst_direction_error(res.fit.J, qry["J"])))
                errs.setdefault(("worst", "auto", 0), []).append(w)
        print(f"seed {seed} done", flush=True)
    return errs, auto


def _err(J: np.ndarray, J_ref: np.ndarray) -> float:
    return float(np.nanmean(frobenius_error(J, J_ref)))


def ci(x: list[float]) -> tuple[float, float]:
    a = np.asarray(x)
    half = T95.get(len(a), 2.0) * a.std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else np.nan
    return float(a.mean()), float(half)


def plot(errs: dict[tuple[str, str, int], list[float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = [cond_name(k, f) for k, f in CONDITIONS]
    fig, axes = plt.subplots(1, len(conds), figsize=(4 * len(conds), 4), sharey=True)
    for ax, c in zip(axes, conds, strict=True):
        for model in MODELS:
            ks = _ks(model)
            m = [ci(errs[c, model, k]) for k in ks]
            ax.errorbar(ks, [v for v, _ in m], yerr=[h for _, h in m], marker="o", ms=3,
                        capsize=2, label=model)  # fmt: skip
        a, _ = ci(errs[c, "auto", 0])
        ax.axhline(a, color="k", ls=":", lw=1, label="auto / auto")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(c)
        ax.set_xlabel("K")
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel(r"mean $\|\hat J - J_{ref}\|_F$ (px/rad)")
    axes[0].legend(fontsize=7)
    fig.suptitle("IRLS-GM: error against K per local model (P = 2000, 1 px noise, 95 % CI)")
    fig.tight_layout()
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def fragment(
    errs: dict[tuple[str, str, int], list[float]],
    auto: dict[str, Any],
    seeds: int,
    n_q: int,
    servo: list[tuple[str, str]],
    seconds: float,
) -> str:
    conds = [cond_name(k, f) for k, f in CONDITIONS]
    out = [
        "## Beyond the paper: local models",
        "",
        f"Generated by `datasets/beyond-paper/models.sh` ({seconds:.0f} s on this machine).  "
        f"{seeds} seeds (memory seed s, queries s + 100, corruption s + 7, s = 1..{seeds}); "
        f"per seed a memory of P = 2000 pairs with 1 px noise and {n_q} queries with 1 px "
        "noise and exact J, as in Fig. 5 (`noise-free`: the same poses without noise); "
        "corruptions of one marker a row.  IRLS-GM, pair "
        "weighting, centred start; each cell the mean over seeds of the mean "
        "||J_hat - J_ref||_F (px/rad) over the queries, +- the 95 % t-interval over seeds.  "
        "`linear` is the paper's eq. (6); cubic only at K = 400 (its cost).  `auto / auto` "
        "is `vmj estimate --model auto --k auto` (model and K chosen per memory by the "
        "held-out criterion).",
        "",
        "![error vs K per model](figures/beyond-models-k.png)",
        "",
        "| model | K | " + " | ".join(conds) + " | worst direction (clean) |",
        "|---|---:|" + "---:|" * (len(conds) + 1),
    ]
    rows = [(m, k) for m in MODELS for k in _ks(m)] + [("auto", 0)]
    for m, k in rows:
        cells = []
        for c in conds:
            a, h = ci(errs[c, m, k])
            cells.append(f"{a:.1f} +- {h:.1f}")
        w, wh = ci(errs["worst", m, k])
        kk = "auto" if m == "auto" else str(k)
        out.append(
            f"| {m} | {kk} | " + " | ".join(cells) + f" | {100 * w:.1f} % +- {100 * wh:.1f} |"
        )
    out += ["", "Model and K chosen by `auto / auto` (count over seeds):", ""]
    for c in conds:
        picks = auto[c]
        counts = ", ".join(f"{p} x{picks.count(p)}" for p in sorted(set(picks)))
        out.append(f"- {c}: {counts}")
    base = ci(errs["clean", "linear", 100])[0]
    best = min(rows[:-1], key=lambda mk: ci(errs["clean", mk[0], mk[1]])[0])
    out += [
        "",
        f"On the clean memory the best fixed cell is {best[0]} at K = {best[1]} "
        f"({ci(errs['clean', *best])[0]:.1f} px/rad, against {base:.1f} for the paper's "
        "linear fit at K = 100): the curvature terms let K grow.  Cubic needs more "
        "neighbours than P = 2000 gives for its 35 unknowns a feature, so `auto` leaves "
        "it out.",
    ]
    out += ["", "Under outliers (one marker a row):", ""]
    for c in conds[2:]:
        b = min(rows[:-1], key=lambda mk: ci(errs[c, mk[0], mk[1]])[0])
        out.append(
            f"- {c}: the best fixed cell is {b[0]} at K = {b[1]} "
            f"({ci(errs[c, *b])[0]:.1f}; the paper's linear K = 100: "
            f"{ci(errs[c, 'linear', 100])[0]:.1f}; `auto / auto`: {ci(errs[c, 'auto', 0])[0]:.1f})."
        )
    if servo:
        out += ["", "### Servo effect", "",
                "`vmj servo-stats`, clean data, on the default scenario and on the WAM's "
                "far-reaching task `reach-far-wam4` (docs/robots.md), the same start/goal "
                "pairs for both models (the recipe's command lines):",
                ""]  # fmt: skip
        for title, table in servo:
            out += [f"{title}", "", table.strip(), ""]
    return "\n".join(out).rstrip() + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--docs", type=Path, required=True)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--servo", nargs="*", default=[], help="TITLE:=TABLE.md pairs")
    a = ap.parse_args()
    t0 = time.perf_counter()
    errs, auto = study(a.seeds, a.queries)
    plot(errs, a.docs / "figures" / "beyond-models-k.png")
    servo = []
    for item in a.servo:
        title, _, path = item.rpartition(":=")
        lines = Path(path).read_text().splitlines()
        made = [ln for ln in lines if ln.startswith("Produced by")]
        table = [ln for ln in lines if ln.startswith("|")]
        servo.append((title, "\n\n".join(["\n".join(made), "\n".join(table)])))
    text = fragment(errs, auto, a.seeds, a.queries, servo, time.perf_counter() - t0)
    with io.atomic_path(a.docs / "beyond-paper-models.md") as tmp:
        tmp.write_text(text)
    print(f"wrote {a.docs / 'beyond-paper-models.md'} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
