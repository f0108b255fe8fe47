"""The markdown fragment of the study beyond the paper (numbers from study.py, never typed)."""

from __future__ import annotations

from typing import Any

from vmj.estimation.kselect import CANDIDATES, HELD_OUT, VALIDATION

K = 200
WEIGHTINGS = ("pair", "marker", "feature")
VARIANTS = [(w, i) for i in ("centred", "ransac") for w in WEIGHTINGS]


def _config_label(kind: str, markers: int) -> str:
    return "frame (all markers)" if kind == "frame" else f"{kind}, {markers} a row"


def _configs(rows: list[dict[str, Any]]) -> list[tuple[str, int]]:
    return list(dict.fromkeys((r["type"], r["markers"]) for r in rows))


def _sel(rows: list[dict[str, Any]], **key: Any) -> list[dict[str, Any]]:
    return sorted(
        (r for r in rows if all(r[k] == v for k, v in key.items())), key=lambda r: r["fraction"]
    )


def _one(rows: list[dict[str, Any]], **key: Any) -> dict[str, Any] | None:
    got = _sel(rows, **key)
    return got[0] if got else None


def _breakdown(rows: list[dict[str, Any]], bound: float) -> str:
    """The largest fraction up to which every level stays within ``bound``."""
    held = None
    for r in rows:
        if not r["mean"] <= bound:
            break
        held = r["fraction"]
    return "—" if held is None else f"{100 * held:.0f} %"


def _weighting_tables(rows: list[dict[str, Any]], clean: float, clean_sub: float) -> list[str]:
    head = "| corruption | " + " | ".join(f"{w}, {i}" for w, i in VARIANTS) + " |"
    rule = "|---|" + "---:|" * len(VARIANTS)
    out = [
        f"Largest fraction of corrupted rows up to which the mean error stays within 1.5x the "
        f"paper's clean error (IRLS-GM, pair weighting, centred start: {clean:.0f} px/rad on "
        f"the centred queries, {clean_sub:.0f} on the ransac subset):",
        "",
        head,
        rule,
    ]
    for kind, m in _configs(rows):
        cells = []
        for w, i in VARIANTS:
            base = clean if i == "centred" else clean_sub
            cells.append(
                _breakdown(_sel(rows, type=kind, markers=m, weighting=w, init=i), 1.5 * base)
            )
        out.append(f"| {_config_label(kind, m)} | " + " | ".join(cells) + " |")
    out += ["", "Mean error (px/rad) at 40 % / 60 % / 100 % of rows corrupted:", "", head, rule]
    for kind, m in _configs(rows):
        cells = []
        for w, i in VARIANTS:
            vals = []
            for f in (0.4, 0.6, 1.0):
                r = _one(rows, type=kind, markers=m, weighting=w, init=i, fraction=f)
                vals.append(f"{r['mean']:.0f}" if r is not None else "n/a")
            cells.append(" / ".join(vals))
        out.append(f"| {_config_label(kind, m)} | " + " | ".join(cells) + " |")
    return out


def _floor(label: str, value: float | None, bound: float, base: float) -> str:
    if value is None:
        return f"- {label}: not measured."
    verdict = "holds" if value <= bound * base else "does not hold"
    return f"- {label}: {value:.0f} px/rad = {value / base:.2f}x (bound {bound}x): {verdict}."


def _floors(rows: list[dict[str, Any]], clean: float, clean_sub: float) -> list[str]:
    def mean(**key: Any) -> float | None:
        r = _one(rows, **key)
        return None if r is None else float(r["mean"])

    lines = ["Floors of the issue, checked on these runs:", ""]
    for kind in ("occlusion", "mistracking"):
        v = mean(type=kind, markers=1, fraction=0.9, weighting="marker", init="centred")
        lines.append(_floor(f"marker weighting, 90 % {kind}, one marker a row", v, 1.5, clean))
        v = mean(type=kind, markers=2, fraction=0.4, weighting="marker", init="centred")
        lines.append(_floor(f"marker weighting, 40 % {kind}, two markers a row", v, 1.5, clean))
    v = mean(type="frame", markers=1, fraction=0.6, weighting="pair", init="ransac")
    lines.append(_floor("ransac start (pair), 60 % whole-frame outliers", v, 2.0, clean_sub))
    v = mean(type="occlusion", markers=1, fraction=0.0, weighting="marker", init="centred")
    lines.append(_floor("marker weighting on the clean memory", v, 1.1, clean))
    v = mean(type="occlusion", markers=1, fraction=0.0, weighting="pair", init="ransac")
    lines.append(_floor("ransac start on the clean memory", v, 1.1, clean_sub))
    nan = [r for r in rows if r["unestimated"] > 0]
    worst = max(nan, key=lambda r: r["unestimated"] / r["queries"], default=None)
    if worst is None:
        lines.append("- Every query had every row of J estimated (no NaN rows).")
    else:
        lines.append(
            f"- Queries with rows of J left unestimated (marker/feature with too few inliers; "
            f"left out of the means): at most {worst['unestimated']} of {worst['queries']} "
            f"({worst['type']}, {worst['markers']} a row, {100 * worst['fraction']:.0f} %, "
            f"{worst['weighting']}, {worst['init']})."
        )
    return lines


def _k_table(rows: list[dict[str, Any]]) -> list[str]:
    cols = [f"K={k}" for k in CANDIDATES]
    out = [
        "| P | noise | " + " | ".join(cols) + " | auto (K chosen) | auto / best fixed | "
        "time auto / K=200 | time auto / chosen K |",
        "|---:|---:|" + "---:|" * (len(cols) + 4),
    ]
    ratios = []
    for r in rows:
        fixed = {c: r[c] for c in cols if c in r}
        best = min(fixed.values())
        ratio = r["auto"] / best
        ratios.append(ratio)
        cells = [f"{fixed[c]:.0f}" if c in fixed else "—" for c in cols]
        t200 = r["t_auto"] / r["t200"] if "t200" in r else float("nan")
        tk = r["t_auto"] / r[f"t{r['auto_k']}"]
        out.append(
            f"| {r['P']} | {r['noise_px']} px | "
            + " | ".join(cells)
            + f" | {r['auto']:.0f} ({r['auto_k']}) | {ratio:.2f} | {t200:.1f}x | {tk:.1f}x |"
        )
    out += [
        "",
        f"Worst ratio of K auto to the best fixed K: {max(ratios):.2f} (floor 1.15: "
        f"{'holds' if max(ratios) <= 1.15 else 'does not hold'}).",
    ]
    return out


def write_fragment(
    wrows: list[dict[str, Any]],
    krows: list[dict[str, Any]],
    size: dict[str, float],
    clean_sub: float,
    n_ransac: int,
    seconds: float,
) -> str:
    clean_row = _one(wrows, type="occlusion", markers=1, fraction=0.0, weighting="pair",
                     init="centred")  # fmt: skip
    assert clean_row is not None
    clean = float(clean_row["mean"])
    n = clean_row["queries"]
    sig = ", ".join(f"{v:.0f}" for name, v in size.items() if name.startswith("sigma"))
    lines = [
        "## Beyond the paper",
        "",
        "Generated by `datasets/beyond-paper/study.sh` (vmj calls and a library script; "
        f"{seconds:.0f} s on this machine).  Memory: P = 2000 pairs, 1 px noise, as in Fig. 5; "
        f"{n} scored queries ({n_ransac} of them for the ransac start, which is slow: seeded "
        f"minimal subsets; it runs on both backends); IRLS-GM with K = {K}; every corruption "
        "drawn with seed 3.",
        "",
        "### The size of J_ref",
        "",
        f"Over {size['n']:.0f} query poses of the default scene, ||J_ref||_F is "
        f"{size['fro_mean']:.0f} px/rad on average (median {size['fro_median']:.0f}, "
        f"range {size['fro_min']:.0f} - "
        f"{size['fro_max']:.0f}); the median singular values are {sig} px/rad.  The two weak "
        "directions carry a few percent of the norm: a small Frobenius error can hide a large "
        "relative error along them (the `worst_direction_error` column).",
        "",
        "### Per-marker and per-feature weights, the ransac start",
        "",
        "![weightings](figures/beyond-weighting.png)",
        "",
        *_weighting_tables(wrows, clean, clean_sub),
        "",
        *_floors(wrows, clean, clean_sub),
        "",
        "### K chosen from the data (`--k auto`)",
        "",
        f"For each estimator, {VALIDATION} memory pairs are drawn (seeded); around each, its "
        f"{HELD_OUT} nearest pairs are held out and J is estimated from the next K; the loss "
        "of K is the mean over the drawn pairs of the median prediction error of the "
        "differences between the held-out pairs.  The smallest loss over "
        f"{{{', '.join(map(str, CANDIDATES))}}} (capped by P) wins.  Mean error over "
        f"{krows[0]['queries']} queries, IRLS-GM:",
        "",
        "![K auto](figures/beyond-k-auto.png)",
        "",
        *_k_table(krows),
        "",
        "### Local models",
        "",
        "Affine, quadratic and cubic local fits, and model and K chosen together: "
        "[beyond-paper-models.md](beyond-paper-models.md) (`datasets/beyond-paper/models.sh`).",
        "",
    ]
    return "\n".join(lines)
