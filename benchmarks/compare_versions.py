"""Run the same vmj command lines with two versions of the code and compare what they write.

    python benchmarks/compare_versions.py --old main --new .
    python benchmarks/compare_versions.py --old ../vmj-before --new . --only estimate-init,sweep
    python benchmarks/compare_versions.py --old HEAD~3 --new . --keep out/compare --tolerance 1e-9
    python benchmarks/compare_versions.py --list

The check a refactor owes before it lands: every command writes the same results as
before, except provenance.  ``--old`` is a directory holding a vmj checkout or a git
revision (checked out with ``git worktree add --detach`` into the temporary directory and
removed afterwards); ``--new`` is a checkout (default: this one).  Exit status 0 when
every compared output is ``identical`` or ``within`` the tolerance, 1 when one is
``DIFFERENT`` or ``missing``, 2 for a usage error.

How it runs.  ``CASES`` below is the fixed list: each case is a name and a sequence of
vmj command lines with relative paths, run in order in the case's own empty directory
(later commands read what earlier ones wrote; a few dataset files of the side's checkout,
plans written by this script, and with ``uses`` the outputs of an earlier case are placed
there first, and are not compared again).  Each side runs every command
as ``python -m vmj ...`` with ``PYTHONPATH=<checkout>`` (checked: ``vmj`` must import from
that checkout), the same environment for both sides: one thread for BLAS/OpenMP/numba,
``PYTHONHASHSEED=0``, ``COLUMNS=120``, and ``NUMBA_CACHE_DIR`` a directory of the side's
own so compiled caches do not mix.  The sides run one after the other (``--parallel``:
both at once, one process each; only worth it on an idle machine).  About 2-3 minutes a
side on a 2-core machine, most of it process start-up and compiling the numba kernels into
the side's empty cache.

What is compared, per case: the exit status of every command; its stdout (``--json``
output parsed as JSON, anything else as text); every file the case wrote (figures are not
written: no ``--figure``/``--plot``/``servo-plot``).

- Parquet: schema (names, types, nullability, field metadata; the ``ARROW:schema``
  key-value entry decoded and compared without its copy of the metadata), row count, and
  each column bit for bit in row order.  A float column that differs gets the count of
  values that differ and the largest ``|a - b| / max(|a|, |b|, tiny)``; NaN positions and
  nulls must match.  Key-value metadata byte for byte, except ``vmj``: that provenance JSON
  is compared too but its differences are reported apart, as ``provenance`` (the
  top-level fields that differ and the first leaf paths), and never fail the run.
- JSON (stdout of ``--json``, ``*.json`` files): parsed, compared value by value (floats
  with the tolerance, everything else exactly).  Volatile keys are dropped first, on both
  sides, with their subtrees: a key is volatile when, lower-cased, it contains ``time``,
  ``elapsed``, ``second``, ``duration``, ``s_per`` or ``ms_per``, or ends with ``_s`` or
  ``_ms`` (today: ``seconds`` of collect/import/estimate/sweep, ``stages_s`` and
  ``estimate_s`` of sweep, ``wall_time_s`` and ``estimator_ms_per_step`` of servo; the
  keys dropped are listed after the table).  Keys ``vmj_version``, ``code`` (the sweep's
  source fingerprint), ``key`` (a sweep cell's hash, which includes the fingerprint) and
  ``provenance`` are provenance: reported apart, not failures.
- Text (Markdown, TOML, stdout without ``--json``): byte for byte.
- Every text and JSON output has the side's absolute paths (its case directory and its
  checkout) replaced by ``<work>`` and ``<root>`` first.
- File names: a sweep names files by a hash of the cell and of vmj's source
  (``part-<16 hex>.parquet``, ``memory-<16 hex>.parquet``), which any edit of the code
  changes; such a name is matched as ``part-<key>.parquet`` within its directory.

Run against itself (``--old X --new X``) every output is ``identical``: apart from the
JSON timings above nothing vmj writes varies between runs, so no Parquet column needs a
rule of its own.  A new volatile column would show as ``DIFFERENT`` there; give it a
narrow, named rule here rather than skipping its file.

Verdicts: ``identical`` (equal, provenance aside); ``within`` (floats differ, the largest
relative difference is at most ``--tolerance``, default 1e-9, printed); ``DIFFERENT`` (with
the details); ``missing`` (on one side only).  ``--keep DIR`` keeps both sides' directories
(``DIR/old``, ``DIR/new``, each with ``log.json``: every command, exit status, stdout,
stderr and seconds) for inspection.
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
COMMAND_TIMEOUT_S = 600

# ----------------------------------------------------------------------------- the cases

Command = tuple[str, ...]


@dataclass(frozen=True)
class Case:
    """A name, the vmj command lines it runs in order, and the files placed first."""

    name: str
    commands: tuple[Command, ...]
    inputs: tuple[str, ...] = ()  # checkout-relative paths copied into the case directory
    plans: tuple[tuple[str, str], ...] = ()  # (file name, text) written by this script
    uses: str | None = None  # a case whose outputs are copied in first (run before, if --only)


def cmd(line: str) -> Command:
    """A command line as typed (after ``vmj``), split on spaces; no quoting needed here."""
    return tuple(line.split())


MEMORY = cmd("collect --n 1500 --seed 1 --noise-px 1 -o memory.parquet")
QUERIES = cmd("collect --n 200 --seed 2 --noise-px 1 --reference -o queries.parquet")
CORRUPTED = cmd(
    "corrupt memory.parquet --type occlusion --fraction 0.3 --seed 3 -o memory-30.parquet"
)
EST_INPUTS = (MEMORY, QUERIES, CORRUPTED)
EST = "estimate memory-30.parquet --queries queries.parquet"
ESTIMATORS = "lls,irls-gm,irls-bw,irls-huber,irls-l1,irls-cauchy,irls-ls"

YOUR_ROBOT = "datasets/your-robot"
ARM4 = ("--joints", "joint_*", "--features", "mk*_[uv]", "--visible", "mk*_ok", "--degrees")
ARM6 = cmd("--joints q --features features --visible visible")

SWEEP_PLAN = """\
# datasets/paper-fig5-6/fig5.toml, small: 1000 pairs, 100 queries, 2 fractions, K 50/100
[memory]
n = 1000
seed = 1
noise_px = 1.0

[queries]
n = 100
seed = 2
noise_px = 1.0
reference = "exact"

[corrupt]
type = ["occlusion", "mistracking"]
fraction = [0.0, 0.3]
seed = 3

[estimate]
estimator = ["lls", "irls-bw", "irls-gm"]
k = [50, 100]
"""

SERVO_PLAN = """\
[servo]
estimator = ["lls", "irls-gm"]
steps = 30
seed = [0, 1]
"""

SERVO_ESTIMATORS = [
    "lls",
    "irls-ls",
    "irls-l1",
    "irls-huber",
    "irls-bw",
    "irls-gm",
    "irls-cauchy",
    "broyden",
    "rls",
    "analytic",
]


CORRUPT = "corrupt memory.parquet --seed 3"
CASES: tuple[Case, ...] = (
    Case(
        "collect",
        (
            cmd("collect --n 1500 --seed 1 -o memory.parquet --json"),
            cmd("collect --n 1500 --seed 1 --noise-px 1 -o memory-noisy.parquet"),
            cmd("collect --n 200 --seed 2 --reference -o queries.parquet --json"),
            cmd("collect --n 100 --seed 2 --reference orthogonal -o queries-orth.parquet"),
            cmd("collect --n 300 --seed 4 --mode walk --episode-length 50 -o walk.parquet"),
            cmd(
                "collect --n 100 --seed 5 --nominal 0,0.6,0,1.4 --half-width 0.2,0.2,0.2,0.2"
                " --width 320 --height 240 --fx 400 --fy 400 -o camera.parquet"
            ),
            cmd("collect --n 10 --nominal 0,0.6 -o bad.parquet"),  # an error: exit 2
        ),
    ),
    Case(
        "collect-image",
        (cmd("collect --n 12 --source image --seed 5 -o image.parquet --json"),),
    ),
    Case(
        "import",
        (
            ("import", "arm4-log.csv", "-o", "memory.parquet", *ARM4, "--drop-missing"),
            ("import", "arm4-log.csv", "-o", "no-drop.parquet", *ARM4),  # exit 2
            (
                *("import", "arm4-queries.csv", "-o", "queries.parquet", *ARM4),
                *("--reference", "dmk*", "--json"),
            ),
            cmd(
                "corrupt memory.parquet --type mistracking --fraction 0.3 --seed 3"
                " -o memory-30.parquet"
            ),
            cmd(
                "estimate memory.parquet --queries queries.parquet"
                " --estimator lls,irls-gm,irls-bw --k 50,100 -o results-memory.parquet"
            ),
            cmd(
                "estimate memory-30.parquet --queries queries.parquet"
                " --estimator lls,irls-gm,irls-bw --k 50,100 -o results-memory-30.parquet"
            ),
            (
                *("report", "results-memory.parquet", "results-memory-30.parquet"),
                *("--title", "Example arm: estimation error vs outliers"),
                *("--markdown", "report.md", "--k-main", "100"),
            ),
            ("import", "arm6-log.npz", "-o", "arm6-memory.parquet", *ARM6),
            (
                "import",
                "arm6-queries.npz",
                "-o",
                "arm6-queries.parquet",
                *ARM6,
                *cmd("--reference J"),
            ),
            cmd(
                "estimate arm6-memory.parquet --queries arm6-queries.parquet"
                " --estimator lls,irls-gm --k 60 -o arm6-results.parquet --json"
            ),
        ),
        inputs=tuple(
            f"{YOUR_ROBOT}/{f}"
            for f in ("arm4-log.csv", "arm4-queries.csv", "arm6-log.npz", "arm6-queries.npz")
        ),
    ),
    Case(
        "corrupt",
        (
            MEMORY,
            *(
                cmd(f"{CORRUPT} --type {t} --fraction 0.3 -o {t}-30.parquet --json")
                for t in ("occlusion", "mistracking", "frame", "swap")
            ),
            cmd(f"{CORRUPT} --type occlusion --fraction 0.3 --markers 2 -o occ-m2.parquet"),
            cmd(
                f"{CORRUPT} --type mistracking --fraction 0.3 --markers 2 --shift-px 50"
                " -o mis-m2.parquet"
            ),
            cmd(f"{CORRUPT} --type swap --fraction 0.3 --markers 2 -o swap-m2.parquet"),
            cmd(f"{CORRUPT} --type occlusion --fraction 0 -o occ-0.parquet --json"),
            cmd(f"{CORRUPT} --type mistracking --fraction 1.0 -o mis-100.parquet"),
            cmd(f"{CORRUPT} --type frame --fraction 1.0 --shift-px 20 -o frame-100.parquet"),
            cmd(
                "corrupt occlusion-30.parquet --type swap --fraction 0.2 --seed 4 --again"
                " -o again.parquet --json"
            ),
            cmd(
                "corrupt occlusion-30.parquet --type swap --fraction 0.2 --seed 4"
                " -o not-again.parquet"
            ),  # without --again: exit 2
            cmd(f"{CORRUPT} --type occlusion --fraction 0.3 --markers 9 -o m9.parquet"),
        ),
    ),
    Case("estimate-inputs", EST_INPUTS),
    Case(
        "estimate-estimators",
        (cmd(f"{EST} --estimator {ESTIMATORS} --k 30,100,200 -o results.parquet --json"),),
        uses="estimate-inputs",
    ),
    Case(
        "estimate-default",
        (
            cmd(f"{EST} -o results.parquet"),
            cmd("estimate memory.parquet --queries queries.parquet -o results-clean.parquet"),
        ),
        uses="estimate-inputs",
    ),
    Case(
        "estimate-radius",
        (cmd(f"{EST} --estimator lls,irls-gm,irls-bw --radius 0.05 -o results.parquet"),),
        uses="estimate-inputs",
    ),
    Case(
        "estimate-weighting",
        tuple(
            cmd(
                f"{EST} --estimator lls,irls-gm,irls-bw --k 100 --weighting {w}"
                f" -o results-{w}.parquet --json"
            )
            for w in ("pair", "marker", "feature")
        ),
        uses="estimate-inputs",
    ),
    Case(
        "estimate-init",
        (
            *(
                cmd(f"{EST} --estimator irls-gm,irls-bw --k 100 --init {i} -o results-{i}.parquet")
                for i in ("literal", "ones", "ransac")
            ),
            cmd(
                f"{EST} --estimator irls-gm --k 100 --init ransac --seed 7"
                " --weighting marker -o results-ransac-marker.parquet"
            ),
        ),
        uses="estimate-inputs",
    ),
    Case(
        "estimate-scale",
        (
            cmd(
                f"{EST} --estimator irls-gm,irls-bw,irls-huber --k 100 --scale residual"
                " -o results.parquet"
            ),
        ),
        uses="estimate-inputs",
    ),
    Case(
        "estimate-backend",
        (
            *(
                cmd(
                    f"{EST} --estimator lls,irls-gm,irls-bw --k 100,200 --backend {b}"
                    f" -o results-{b}.parquet"
                )
                for b in ("auto", "numpy", "numba")
            ),
            cmd(
                f"{EST} --estimator irls-gm --k 100 --backend numba --weighting marker"
                " -o results-numba-marker.parquet"
            ),
        ),
        uses="estimate-inputs",
    ),
    Case(
        "estimate-k-auto",
        (cmd(f"{EST} --estimator lls,irls-gm --k auto -o results.parquet --json"),),
        uses="estimate-inputs",
    ),
    Case(
        "estimate-options",
        (
            cmd("collect --n 100 --seed 8 -o unscored.parquet"),
            cmd(
                f"{EST} --estimator lls,irls-gm --k 100 --tol 1e-9 --max-iter 5"
                " --save-jacobians -o results-jac.parquet"
            ),
            cmd(
                "estimate memory-30.parquet --queries unscored.parquet"
                " --estimator lls,irls-bw --k 100 -o results-unscored.parquet --json"
            ),
            cmd(f"{EST} --estimator irls-gm --k 5000 -o too-big.parquet"),  # exit 2?
        ),
        uses="estimate-inputs",
    ),
    Case(
        "report",
        (
            cmd(
                "corrupt memory.parquet --type mistracking --fraction 0.3 --seed 3"
                " -o memory-mis.parquet"
            ),
            cmd(
                "estimate memory.parquet --queries queries.parquet --k 50,100"
                " -o results-clean.parquet"
            ),
            cmd(f"{EST} --k 50,100 -o results-occ.parquet"),
            cmd(
                "estimate memory-mis.parquet --queries queries.parquet --k 50,100"
                " -o results-mis.parquet"
            ),
            cmd(
                "report results-clean.parquet results-occ.parquet results-mis.parquet"
                " --markdown report.md --json"
            ),
            (
                *("report", "results-clean.parquet", "results-occ.parquet"),
                *("--title", "A title", "--k-main", "50", "--markdown", "report-k50.md"),
            ),
        ),
        uses="estimate-inputs",
    ),
    Case(
        "servo",
        (
            cmd("servo --steps 40 -o run.parquet --json"),
            cmd("servo --list-scenarios"),
            cmd("servo --scenario paper-fig7 --steps 80 --reset-at 40 -o fig7.parquet --json"),
            cmd("servo --scenario paper-fig8 --steps 90 -o fig8.parquet --json"),
            cmd("servo --scenario marker-leaves --steps 60 -o leaves.parquet --json"),
        ),
    ),
    Case(
        "servo-estimators",
        tuple(
            cmd(f"servo --estimator {e} --steps 30 --seed 1 -o run-{e}.parquet --json")
            for e in SERVO_ESTIMATORS
        ),
    ),
    Case(
        "servo-options",
        (
            MEMORY,
            cmd(
                "servo --memory memory.parquet --measurement-outliers mistracking:0.3@0"
                " --control robust --require-converged --steps 60 -o robust.parquet --json"
            ),
            cmd(
                "servo --memory memory.parquet --control robust --control-norm gm"
                " --measurement-outliers swap:0.5@5 --steps 40 -o robust-gm.parquet"
            ),
            cmd(
                "servo --memory memory.parquet --outliers occlusion:0.3@10 --steps 40"
                " --weighting marker -o marker.parquet --json"
            ),
            cmd("servo --steps 40 --backend numpy --no-warm-start -o numpy.parquet"),
            cmd("servo --steps 60 --legs 2 --noise-px 1 --seed 2 -o legs.parquet --json"),
            cmd("servo --estimator broyden --alpha 0.5 --steps 40 -o broyden.parquet"),
            cmd("servo --estimator rls --rho 0.9 --steps 40 -o rls.parquet"),
            cmd("servo --source image --steps 8 -o image.parquet --json"),
            cmd(
                "servo --memory memory.parquet --steps 3 --require-converged -o short.parquet"
            ),  # exit 1: not converged in 3 steps
        ),
    ),
    Case(
        "servo-stats",
        (
            (
                *cmd("servo-stats --trials 2 --estimator lls,irls-gm,broyden,analytic"),
                *("--conditions", "none;occlusion:0.3@0;live:mistracking:0.3@0"),
                *cmd("--control plain,robust --memory-n 1000 --steps 40 --jobs 1"),
                *cmd("--table stats.md -o trials.parquet"),
            ),
        ),
    ),
    Case(
        "sweep",
        (
            cmd("sweep plan.toml -o study --dry-run"),
            cmd("sweep plan.toml -o study --workers 1 --json"),
            cmd("sweep plan.toml -o study --workers 1 --json"),  # resumed: nothing to do
            cmd("report study --markdown report.md --json"),
            cmd("sweep servo-plan.toml -o servo-study --workers 1 --json"),
        ),
        plans=(("plan.toml", SWEEP_PLAN), ("servo-plan.toml", SERVO_PLAN)),
    ),
)


# ---------------------------------------------------------------------------- running


@dataclass
class Run:
    """One command's outcome on one side."""

    argv: Command
    returncode: int
    stdout: str
    stderr: str
    seconds: float


@dataclass
class Side:
    """One version of the code: its checkout and its directory of case outputs."""

    label: str
    root: Path
    base: Path
    runs: dict[str, list[Run]] = field(default_factory=dict)
    placed: dict[str, set[str]] = field(default_factory=dict)  # per case: files put in first
    seconds: float = 0.0

    def case_dir(self, case: Case) -> Path:
        return self.base / "cases" / case.name


def side_env(side: Side) -> dict[str, str]:
    """The environment of every command of a side (the same for both but the paths)."""
    env = dict(os.environ)
    env.pop("PYTHONSTARTUP", None)
    env.update(
        PYTHONPATH=str(side.root),
        NUMBA_CACHE_DIR=str(side.base / "numba-cache"),
        PYTHONHASHSEED="0",
        COLUMNS="120",
        OMP_NUM_THREADS="1",
        OPENBLAS_NUM_THREADS="1",
        MKL_NUM_THREADS="1",
        NUMBA_NUM_THREADS="1",
    )
    return env


def check_import(side: Side) -> None:
    """Fail unless ``python -m vmj`` of this side imports the side's own checkout."""
    r = subprocess.run(
        [sys.executable, "-c", "import vmj; print(vmj.__file__)"],
        env=side_env(side),
        cwd=side.base,
        capture_output=True,
        text=True,
        check=False,
    )
    where = Path(r.stdout.strip()).resolve() if r.returncode == 0 else None
    if where is None or not where.is_relative_to(side.root.resolve()):
        fail(f"{side.label}: vmj does not import from {side.root}: {r.stdout}{r.stderr}")


def run_side(side: Side, cases: Sequence[Case]) -> None:
    """Run every case's commands in order, each case in its own new directory."""
    t0 = time.perf_counter()
    env = side_env(side)
    for case in cases:
        work = side.case_dir(case)
        work.mkdir(parents=True)
        placed = side.placed.setdefault(case.name, set())
        if case.uses is not None:
            used = side.base / "cases" / case.uses
            for path in used.rglob("*"):
                rel = path.relative_to(used)
                if path.is_file() and str(rel) not in side.placed[case.uses]:
                    (work / rel).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(path, work / rel)
                    placed.add(str(rel))
        for given in case.inputs:
            shutil.copyfile(side.root / given, work / Path(given).name)
            placed.add(Path(given).name)
        for name, text in case.plans:
            (work / name).write_text(text)
            placed.add(name)
        runs = side.runs.setdefault(case.name, [])
        for argv in case.commands:
            t1 = time.perf_counter()
            r = subprocess.run(
                [sys.executable, "-m", "vmj", *argv],
                cwd=work,
                env=env,
                capture_output=True,
                text=True,
                timeout=COMMAND_TIMEOUT_S,
                check=False,
            )
            runs.append(Run(argv, r.returncode, r.stdout, r.stderr, time.perf_counter() - t1))
        spent = sum(r.seconds for r in runs)
        print(f"  {side.label}: {case.name}: {len(runs)} commands, {spent:.1f} s", file=sys.stderr)
    side.seconds = time.perf_counter() - t0
    log = {name: [vars(r) for r in runs] for name, runs in side.runs.items()}
    (side.base / "log.json").write_text(json.dumps(log, indent=1))


# -------------------------------------------------------------------------- comparing

WITHIN_TOL = 1e-9
TINY = float(np.finfo(np.float64).tiny)
VOLATILE_PARTS = ("time", "elapsed", "second", "duration", "s_per", "ms_per")
VOLATILE_ENDS = ("_s", "_ms")
PROVENANCE_KEYS = frozenset({"vmj_version", "code", "key", "provenance"})
SKIPPED_SUFFIXES = frozenset({".png", ".svg", ".pdf"})
HASHED_NAME = re.compile(r"^(?P<stem>[A-Za-z_]+)-[0-9a-f]{16}(?P<suffix>\.parquet)$")


@dataclass
class Verdict:
    """The comparison of one output: the worst finding, its details, provenance apart."""

    status: str = "identical"  # identical | within | DIFFERENT | missing
    max_rel: float = 0.0
    details: list[str] = field(default_factory=list)  # what fails
    close_details: list[str] = field(default_factory=list)  # what differs within tolerance
    provenance: list[str] = field(default_factory=list)

    def differ(self, detail: str) -> None:
        self.status = "DIFFERENT" if self.status != "missing" else self.status
        self.details.append(detail)

    def close(self, rel: float, detail: str) -> None:
        """Floats differ by at most ``rel`` relative: within the tolerance or DIFFERENT."""
        self.max_rel = max(self.max_rel, rel)
        if rel > tolerance():
            self.differ(detail)
        else:
            if self.status == "identical":
                self.status = "within"
            self.close_details.append(detail)

    def label(self) -> str:
        if self.status == "within":
            return f"within {tolerance():g} (max rel {self.max_rel:.2e})"
        return self.status


_TOLERANCE = [WITHIN_TOL]
DROPPED_KEYS: set[str] = set()


def tolerance() -> float:
    return _TOLERANCE[0]


def is_volatile(key: str) -> bool:
    k = key.lower()
    return any(p in k for p in VOLATILE_PARTS) or k.endswith(VOLATILE_ENDS)


def rel_diff(a: float, b: float) -> float:
    if a == b:
        return 0.0
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b), TINY)


def json_diff(a: Any, b: Any, path: str, v: Verdict, prov: bool) -> None:
    """Record the differences of two parsed JSON values into ``v`` (provenance apart)."""
    if isinstance(a, dict) and isinstance(b, dict):
        for key in sorted(set(a) | set(b), key=str):
            sub = f"{path}.{key}" if path else str(key)
            if is_volatile(str(key)):
                DROPPED_KEYS.add(str(key))
                continue
            is_prov = prov or key in PROVENANCE_KEYS
            if key not in a or key not in b:
                side = "old" if key in a else "new"
                note(v, is_prov, f"{sub}: only in {side}")
            else:
                json_diff(a[key], b[key], sub, v, is_prov)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            note(v, prov, f"{path}: {len(a)} vs {len(b)} items")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            json_diff(x, y, f"{path}[{i}]", v, prov)
    elif (
        isinstance(a, float | int)
        and isinstance(b, float | int)
        and not isinstance(a, bool)
        and not isinstance(b, bool)
        and (isinstance(a, float) or isinstance(b, float))
    ):
        if a != b and not (math.isnan(a) and math.isnan(b)):
            if prov:
                v.provenance.append(f"{path}: {a!r} vs {b!r}")
            else:
                v.close(rel_diff(float(a), float(b)), f"{path}: {a!r} vs {b!r}")
    elif a != b or type(a) is not type(b):
        note(v, prov, f"{path}: {short(a)} vs {short(b)}")


def note(v: Verdict, prov: bool, detail: str) -> None:
    if prov:
        v.provenance.append(detail)
    else:
        v.differ(detail)


def short(x: Any, n: int = 60) -> str:
    s = json.dumps(x) if not isinstance(x, str) else repr(x)
    return s if len(s) <= n else s[: n - 3] + "..."


def compare_json_text(a: str, b: str, v: Verdict) -> None:
    try:
        ja, jb = json.loads(a), json.loads(b)
    except json.JSONDecodeError as e:
        v.differ(f"not JSON: {e}")
        return
    json_diff(ja, jb, "", v, prov=False)


def compare_text(a: str, b: str, v: Verdict) -> None:
    if a == b:
        return
    la, lb = a.splitlines(), b.splitlines()
    for i, (x, y) in enumerate(zip(la, lb, strict=False)):
        if x != y:
            v.differ(f"line {i + 1}: {x[:70]!r} vs {y[:70]!r}")
            return
    v.differ(f"{len(la)} vs {len(lb)} lines")


def provenance_diff(a: bytes, b: bytes, v: Verdict) -> None:
    """The ``vmj`` provenance: the top-level fields that differ and the first leaves."""
    try:
        ja, jb = json.loads(a), json.loads(b)
    except json.JSONDecodeError:
        if a != b:
            v.provenance.append("vmj metadata differs (not JSON)")
        return
    if ja == jb:
        return
    scratch = Verdict()
    json_diff(ja, jb, "", scratch, prov=True)
    if not isinstance(ja, dict) or not isinstance(jb, dict):
        v.provenance.append("vmj metadata differs")
        return
    tops = sorted(k for k in set(ja) | set(jb) if ja.get(k) != jb.get(k))
    first = "; ".join(scratch.provenance[:3])
    more = len(scratch.provenance) - 3
    v.provenance.append(
        f"vmj metadata: top-level {', '.join(tops)} differ ({first}"
        + (f"; {more} more" if more > 0 else "")
        + ")"
    )


def arrow_schema(meta: dict[bytes, bytes]) -> Any:
    raw = meta.get(b"ARROW:schema")
    if raw is None:
        return None
    return pa.ipc.read_schema(pa.py_buffer(base64.b64decode(raw))).remove_metadata()


def compare_metadata(ma: dict[bytes, bytes], mb: dict[bytes, bytes], v: Verdict) -> None:
    for key in sorted(set(ma) | set(mb)):
        name = key.decode(errors="replace")
        if key not in ma or key not in mb:
            v.differ(f"metadata key {name!r} only in {'old' if key in ma else 'new'}")
        elif key == b"vmj":
            provenance_diff(ma[key], mb[key], v)
        elif key == b"ARROW:schema":
            sa, sb = arrow_schema(ma), arrow_schema(mb)
            if not sa.equals(sb, check_metadata=True):
                v.differ("ARROW:schema (without its metadata) differs")
        elif ma[key] != mb[key]:
            v.differ(f"metadata {name!r} differs")


def float_diff(name: str, xa: Any, xb: Any, v: Verdict) -> None:
    """A float column: bits equal, or NaN positions equal and the largest relative diff."""
    a = np.asarray(xa, dtype=np.float64)
    b = np.asarray(xb, dtype=np.float64)
    if np.array_equal(a.view(np.uint64), b.view(np.uint64)):
        return
    nan_a, nan_b = np.isnan(a), np.isnan(b)
    if not np.array_equal(nan_a, nan_b):
        rows = np.flatnonzero(nan_a != nan_b)
        v.differ(f"{name}: NaN at {rows.size} different rows (first {rows[0]})")
        return
    ok = ~nan_a
    differ = ok & (a.view(np.uint64) != b.view(np.uint64))
    n = int(differ.sum())
    if n == 0:  # only NaN payloads differ
        return
    with np.errstate(invalid="ignore", over="ignore"):
        scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), TINY)
        rel = np.where(a == b, 0.0, np.abs(a - b) / scale)
    rel = np.where(np.isfinite(rel), rel, np.inf)
    rel[~differ] = 0.0
    i = int(np.argmax(rel))
    v.close(
        float(rel[i]),
        f"{name}: {n} values differ, max rel {rel[i]:.3e} at row {i}"
        f" ({float(a[i])!r} vs {float(b[i])!r})",
    )


def column_diff(name: str, ca: Any, cb: Any, v: Verdict) -> None:
    if not ca.type.equals(cb.type):
        return  # reported with the schema
    if not ca.is_null().equals(cb.is_null()):
        v.differ(f"{name}: nulls at different rows")
        return
    if pa.types.is_floating(ca.type):
        float_diff(name, ca.to_numpy(zero_copy_only=False), cb.to_numpy(zero_copy_only=False), v)
    elif not ca.equals(cb):
        la, lb = ca.to_pylist(), cb.to_pylist()
        rows = [i for i, (x, y) in enumerate(zip(la, lb, strict=True)) if x != y]
        i = rows[0]
        v.differ(f"{name}: {len(rows)} values differ, first row {i}: {la[i]!r} vs {lb[i]!r}")


def compare_parquet(a: Path, b: Path, v: Verdict) -> None:
    fa, fb = pq.ParquetFile(a), pq.ParquetFile(b)
    ta, tb = fa.read(), fb.read()
    compare_metadata(fa.metadata.metadata or {}, fb.metadata.metadata or {}, v)
    sa, sb = ta.schema.remove_metadata(), tb.schema.remove_metadata()
    if not sa.equals(sb, check_metadata=True):
        fields_a = {f.name: f for f in sa}
        fields_b = {f.name: f for f in sb}
        only_a = [n for n in sa.names if n not in fields_b]
        only_b = [n for n in sb.names if n not in fields_a]
        changed = [
            f"{n} {fields_a[n].type}->{fields_b[n].type}"
            for n in sa.names
            if n in fields_b and not fields_a[n].equals(fields_b[n], check_metadata=True)
        ]
        parts = [f"only old: {only_a}" if only_a else "", f"only new: {only_b}" if only_b else ""]
        parts += [f"changed: {changed}" if changed else ""]
        if not (only_a or only_b or changed):
            parts = ["column order differs"]
        v.differ("schema: " + "; ".join(p for p in parts if p))
    if ta.num_rows != tb.num_rows:
        v.differ(f"rows: {ta.num_rows} vs {tb.num_rows}")
        return
    for name in sa.names:
        if name in sb.names:
            ca = ta.column(name).combine_chunks()
            cb = tb.column(name).combine_chunks()
            column_diff(name, ca, cb, v)


def localise(text: str, side: Side, work: Path) -> str:
    """The side's absolute paths in ``text`` as placeholders (the same for both sides)."""
    for p, token in ((work, "<work>"), (side.base, "<base>"), (side.root, "<root>")):
        text = text.replace(str(p.resolve()), token).replace(str(p), token)
    return text


def compare_file(a: Path, b: Path, old: Side, new: Side, case: Case, v: Verdict) -> None:
    if a.suffix == ".parquet":
        compare_parquet(a, b, v)
        return
    try:
        ta = localise(a.read_text(), old, old.case_dir(case))
        tb = localise(b.read_text(), new, new.case_dir(case))
    except UnicodeDecodeError:
        if a.read_bytes() != b.read_bytes():
            v.differ("bytes differ")
        return
    if a.suffix == ".json":
        compare_json_text(ta, tb, v)
    else:
        compare_text(ta, tb, v)


def output_files(side: Side, case: Case) -> dict[str, Path]:
    """The files a case wrote, by matched name (sweep hashes as ``<key>``)."""
    work = side.case_dir(case)
    placed = side.placed[case.name]
    files: list[tuple[str, Path]] = []
    for path in sorted(work.rglob("*")):
        rel = path.relative_to(work)
        if not path.is_file() or str(rel) in placed or path.suffix in SKIPPED_SUFFIXES:
            continue
        m = HASHED_NAME.match(path.name)
        files.append((str(rel.parent / f"{m['stem']}-<key>{m['suffix']}") if m else str(rel), path))
    names = [name for name, _ in files]
    found: dict[str, Path] = {}
    for name, path in files:  # two hashed names alike in one directory: keep them literal
        found[name if names.count(name) == 1 else str(path.relative_to(work))] = path
    return found


Row = tuple[str, str, Verdict]


def compare_case(old: Side, new: Side, case: Case) -> Iterator[Row]:
    runs_a, runs_b = old.runs[case.name], new.runs[case.name]
    for i, (ra, rb) in enumerate(zip(runs_a, runs_b, strict=True), start=1):
        label = f"#{i} {' '.join(ra.argv[:2])}"
        if ra.returncode != rb.returncode:
            v = Verdict()
            v.differ(f"exit status {ra.returncode} vs {rb.returncode}: {' '.join(ra.argv)}")
            yield case.name, f"{label} exit", v
        if ra.stdout or rb.stdout:
            v = Verdict()
            sa = localise(ra.stdout, old, old.case_dir(case))
            sb = localise(rb.stdout, new, new.case_dir(case))
            if "--json" in ra.argv:
                compare_json_text(sa, sb, v)
            else:
                compare_text(sa, sb, v)
            yield case.name, f"{label} stdout", v
    fa, fb = output_files(old, case), output_files(new, case)
    for name in sorted(set(fa) | set(fb)):
        v = Verdict()
        if name not in fa or name not in fb:
            v.status = "missing"
            v.details.append(f"only in {'old' if name in fa else 'new'}")
        else:
            compare_file(fa[name], fb[name], old, new, case, v)
        yield case.name, name, v


# ---------------------------------------------------------------------------- the table


def print_table(rows: Sequence[Row]) -> None:
    wc = max(len("case"), *(len(r[0]) for r in rows))
    wf = max(len("file"), *(len(r[1]) for r in rows))
    labels = [r[2].label() for r in rows]
    wv = max(len("verdict"), *(len(s) for s in labels))
    print(f"{'case':<{wc}}  {'file':<{wf}}  {'verdict':<{wv}}  details")
    print(f"{'-' * wc}  {'-' * wf}  {'-' * wv}  -------")
    for (case, name, v), label in zip(rows, labels, strict=True):
        shown = v.details + v.close_details  # failures first
        details = "; ".join(d if len(d) < 150 else d[:147] + "..." for d in shown[:3])
        if len(shown) > 3:
            details += f"; {len(shown) - 3} more"
        print(f"{case:<{wc}}  {name:<{wf}}  {label:<{wv}}  {details}".rstrip())


def print_provenance(rows: Sequence[Row]) -> None:
    prov = [(c, n, v) for c, n, v in rows if v.provenance]
    print(f"\nprovenance (reported, not failures): {len(prov)} outputs differ")
    for case, name, v in prov:
        print(f"  {case} {name}: " + "; ".join(v.provenance[:3]))


# -------------------------------------------------------------------------------- main


def resolve_old(old: str, new_root: Path, tmp: Path) -> tuple[Path, str | None]:
    """A checkout directory as is, or a git revision checked out as a worktree."""
    p = Path(old)
    if p.is_dir():
        return p.resolve(), None
    repo = new_root if (new_root / ".git").exists() else ROOT
    rev = subprocess.run(
        ["git", "-C", str(repo), "rev-parse", "--verify", "--quiet", f"{old}^{{commit}}"],
        capture_output=True,
        text=True,
        check=False,
    )
    if rev.returncode != 0:
        fail(f"--old {old}: neither a directory nor a git revision")
    tree = tmp / "old-tree"
    subprocess.run(
        ["git", "-C", str(repo), "worktree", "add", "--detach", "--quiet", str(tree), old],
        check=True,
    )
    return tree, str(repo)


def fail(message: str) -> None:
    """A usage error: one line, exit status 2 (1 is kept for outputs that differ)."""
    print(f"compare_versions: {message}", file=sys.stderr)
    raise SystemExit(2)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--old", help="a vmj checkout directory or a git revision")
    ap.add_argument("--new", default=str(ROOT), help="a vmj checkout (default: this one)")
    ap.add_argument("--only", help="comma list of case names (default: all; see --list)")
    ap.add_argument("--keep", type=Path, help="keep both sides' outputs in this directory")
    ap.add_argument("--tolerance", type=float, default=WITHIN_TOL, help="relative bound")
    ap.add_argument("--parallel", action="store_true", help="run the two sides at once")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    args = ap.parse_args(argv)
    if not args.list and args.old is None:
        ap.error("--old is required")
    return args


def select(only: str | None) -> list[Case]:
    if not only:
        return list(CASES)
    names = [n.strip() for n in only.split(",") if n.strip()]
    known = {c.name: c for c in CASES}
    unknown = [n for n in names if n not in known]
    if unknown:
        fail(f"unknown case {unknown}; cases: {', '.join(known)}")
    chosen = set(names)
    for n in names:  # and the cases they use, before them
        while (n := known[n].uses or "") and n not in chosen:
            chosen.add(n)
    return [c for c in CASES if c.name in chosen]


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.list:
        for c in CASES:
            print(f"{c.name}: {len(c.commands)} commands")
            for line in c.commands:
                print("    vmj " + " ".join(line))
        return 0
    _TOLERANCE[0] = args.tolerance
    cases = select(args.only)
    new_root = Path(args.new).resolve()
    if args.keep is not None:
        if args.keep.exists() and any(args.keep.iterdir()):
            fail(f"--keep {args.keep}: not an empty directory")
        args.keep.mkdir(parents=True, exist_ok=True)
        tmp = args.keep.resolve()
    else:
        tmp = Path(tempfile.mkdtemp(prefix="vmj-compare-"))
    worktree_repo: str | None = None
    old_root = new_root
    try:
        old_root, worktree_repo = resolve_old(args.old, new_root, tmp)
        for root in (old_root, new_root):
            if not (root / "vmj" / "__init__.py").is_file():
                fail(f"{root}: not a vmj checkout (no vmj/__init__.py)")
        sides = [Side("old", old_root, tmp / "old"), Side("new", new_root, tmp / "new")]
        for s in sides:
            s.base.mkdir()
            check_import(s)
        print(f"old: {old_root}\nnew: {new_root}\nwork: {tmp}", file=sys.stderr)
        if args.parallel:
            with ThreadPoolExecutor(max_workers=2) as pool:
                list(pool.map(lambda s: run_side(s, cases), sides))
        else:
            for s in sides:
                run_side(s, cases)
        old, new = sides
        rows = [row for case in cases for row in compare_case(old, new, case)]
    finally:
        if worktree_repo is not None:
            subprocess.run(
                ["git", "-C", worktree_repo, "worktree", "remove", "--force", str(old_root)],
                check=False,
            )
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)
    print_table(rows)
    print_provenance(rows)
    counts = {s: sum(r[2].status == s for r in rows) for s in ("identical", "within")}
    bad = [r for r in rows if r[2].status in ("DIFFERENT", "missing")]
    commands = sum(len(c.commands) for c in cases)
    print(
        f"\n{len(cases)} cases, {commands} commands a side, {len(rows)} outputs compared:"
        f" {counts['identical']} identical, {counts['within']} within {tolerance():g},"
        f" {len(bad)} DIFFERENT or missing"
    )
    print(f"seconds: old {old.seconds:.1f}, new {new.seconds:.1f}")
    if DROPPED_KEYS:
        print(f"volatile JSON keys dropped: {', '.join(sorted(DROPPED_KEYS))}")
    if args.keep is not None:
        print(f"outputs kept in {tmp}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
