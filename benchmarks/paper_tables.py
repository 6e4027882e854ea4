"""The paper's Tables 1/2 (losses) and 4 (networks) on the twin, with seeds and spread.

    python -m benchmarks.paper_tables                      # conf/paper_tables.yaml -> docs/results.md
    python -m benchmarks.paper_tables experiment=paper     # the GPU recipe
    python -m benchmarks.paper_tables 'seeds=[0]' 'rows=...'   # see the YAML for the row format

Every row x seed is one ``train.py`` job, started as the command the results page prints, in
``<out_dir>/runs/<row>/seed<k>``. A job with ``summary.json`` is finished and kept; one with a
``last/`` checkpoint resumes (``resume=true``), so a killed table continues where it stopped.
Each finished run is then evaluated on the test split (``evaluation.pipeline``; its metrics
cached in ``test.json`` beside the run), the first seed of a row also for params, GFLOPs and FPS
at ``profile_input_size``. Per row: mean and sample standard deviation over the seeds. A claim
compares one row with others on one measure; a difference no larger than the larger of the two
rows' seed spreads counts as no difference. ``schedule_check`` trains one row again longer
(``<row>.<iterations>it``), compared seed for seed; ``real_rows`` train on real data folders with
their own class tables (skipped, and listed, while a folder is absent).
"""

from __future__ import annotations

import logging
import os
import re
import shlex
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from core.config import require, to_plain
from core.io import read_json, write_json, write_text
from core.machine import machine_line
from evaluation.pipeline import EvaluateConfig, ProfileConfig, run_evaluation

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
PROG = "python -m benchmarks.paper_tables"
MEASURES = ("overall_accuracy", "miou", "furrow_iou", "params", "gflops", "fps")
EXPECT = ("higher", "lower", "same")
UNITS = {"params": (1e-6, " M"), "gflops": (1.0, " GFLOPs"), "fps": (1.0, " FPS")}  # else IoU/OA points
MEASURE_NAMES = {
    "overall_accuracy": "OA",
    "miou": "mIoU",
    "furrow_iou": "furrow IoU",
    "params": "params",
    "gflops": "GFLOPs",
    "fps": "FPS",
}


@dataclass
class RowConfig:
    """One training configuration: ``overrides`` of ``train.py``, shown in ``tables``; a row of
    ``real_rows`` trains on the data folder ``root`` instead (given last, after ``train_overrides``)."""

    name: str
    label: str
    overrides: list[str]
    tables: list[int] = field(default_factory=lambda: [1])
    root: str | None = None

    def __post_init__(self) -> None:
        require(
            bool(re.fullmatch(r"[A-Za-z0-9_.+-]+", self.name)),
            "rows.name",
            f"{self.name!r}: letters, digits and _ . + - only (it names the run folder)",
        )
        require(all(t in (1, 4) for t in self.tables), "rows.tables", f"{self.name}: tables are 1 or 4")


@dataclass
class ClaimConfig:
    """``row`` against each of ``versus`` on ``measure``: ``expect`` higher, lower or same."""

    text: str
    row: str
    versus: list[str]
    measure: str
    expect: str
    paper: float | None = None

    def __post_init__(self) -> None:
        require(self.measure in MEASURES, "claims.measure", f"{self.measure!r} is not one of {MEASURES}")
        require(self.expect in EXPECT, "claims.expect", f"{self.expect!r} is not one of {EXPECT}")


@dataclass
class ScheduleCheckConfig:
    """What the short schedule costs: ``row`` trained again ``iterations`` long with ``seeds``
    (a subset of the table's, so both schedules are compared seed for seed). The schema's
    default is no check; conf/paper_tables.yaml names the row."""

    row: str = ""
    iterations: int = 1280
    seeds: list[int] = field(default_factory=lambda: [0])

    def __post_init__(self) -> None:
        require(self.iterations > 0, "schedule_check.iterations", f"must be > 0, got {self.iterations}")


@dataclass
class PaperTablesConfig:
    """Schema of conf/paper_tables.yaml (the rows and claims are the YAML's)."""

    experiment: str = "table_cpu"
    seeds: list[int] = field(default_factory=lambda: [0, 1, 2])
    train_overrides: list[str] = field(default_factory=list)
    out_dir: str = "outputs/paper_tables"
    results: str = "docs/results.md"
    device: str = "auto"
    profile_input_size: list[int] = field(default_factory=lambda: [480, 640])
    tables: list[int] = field(default_factory=lambda: [1, 4])
    rows: list[RowConfig] = field(default_factory=list)
    claims: list[ClaimConfig] = field(default_factory=list)
    schedule_check: ScheduleCheckConfig = field(default_factory=ScheduleCheckConfig)
    real_rows: list[RowConfig] = field(default_factory=list)

    def __post_init__(self) -> None:
        require(bool(self.rows), "rows", "no rows to train")
        require(bool(self.tables) and set(self.tables) <= {1, 4}, "tables", f"1 and/or 4, got {self.tables}")
        require(
            bool(self.seeds) and len(set(self.seeds)) == len(self.seeds),
            "seeds",
            f"must be distinct and not empty, got {self.seeds}",
        )
        names = [r.name for r in self.rows]
        every = names + [r.name for r in self.real_rows]
        require(len(set(every)) == len(every), "rows.name", f"row names must be unique, got {every}")
        for row in self.real_rows:
            require(bool(row.root), "real_rows.root", f"{row.name}: the data folder it trains on")
        for claim in self.claims:
            unknown = [n for n in (claim.row, *claim.versus) if n not in names]
            require(not unknown, "claims", f"{claim.text!r} names rows {unknown} that are not in rows")
        check = self.schedule_check
        require(
            check.row in ("", *names),
            "schedule_check.row",
            f"{check.row!r} is not one of the rows {names}",
        )
        require(
            set(check.seeds) <= set(self.seeds),
            "schedule_check.seeds",
            f"{check.seeds} must be among the table's seeds {self.seeds}",
        )

    @property
    def made_rows(self) -> list[RowConfig]:
        """The rows of the tables asked for (``tables``)."""
        return [r for r in self.rows if set(r.tables) & set(self.tables)]

    @property
    def made_claims(self) -> list[ClaimConfig]:
        """The claims whose rows are all made."""
        made = {r.name for r in self.made_rows}
        return [c for c in self.claims if {c.row, *c.versus} <= made]

    @property
    def made_real_rows(self) -> list[RowConfig]:
        """The real-image rows whose data folder exists (the others are listed as not made)."""
        return [r for r in self.real_rows if Path(r.root).is_dir()]

    @property
    def checked_row(self) -> RowConfig | None:
        """The made row the schedule check trains again longer (None: no check)."""
        return next((r for r in self.made_rows if r.name == self.schedule_check.row), None)


@dataclass(frozen=True)
class Job:
    """One ``train.py`` run: a row with a seed, at the experiment's schedule or ``iterations``."""

    row: RowConfig
    seed: int
    run_dir: Path
    iterations: int | None = None

    @property
    def finished(self) -> bool:
        return (self.run_dir / "summary.json").is_file()

    @property
    def resumable(self) -> bool:
        return (self.run_dir / "checkpoints" / "last").is_dir()


def jobs(cfg: PaperTablesConfig, rows: Sequence[RowConfig] | None = None) -> list[Job]:
    """Every row (default: of the tables made) x seed, seeds innermost (a row's runs finish together)."""
    runs = Path(cfg.out_dir) / "runs"
    rows = cfg.made_rows if rows is None else rows
    return [Job(row, seed, runs / row.name / f"seed{seed}") for row in rows for seed in cfg.seeds]


def check_jobs(cfg: PaperTablesConfig) -> list[Job]:
    """The schedule check's runs, in ``<row>.<iterations>it`` beside the row's own (none without one)."""
    row, check = cfg.checked_row, cfg.schedule_check
    if row is None:
        return []
    folder = Path(cfg.out_dir) / "runs" / f"{row.name}.{check.iterations}it"
    return [Job(row, seed, folder / f"seed{seed}", check.iterations) for seed in check.seeds]


def train_command(
    cfg: PaperTablesConfig,
    row: RowConfig,
    seed: int | str,
    run_dir: Path | str,
    *,
    resume: bool = False,
    iterations: int | None = None,
) -> list[str]:
    """The ``train.py`` command of one run (what the results page prints, ``python`` first);
    ``iterations`` replaces the experiment's schedule length, after every other override."""
    command = [
        "python",
        "train.py",
        f"experiment={cfg.experiment}",
        *row.overrides,
        *cfg.train_overrides,
        *([f"dataset.root={row.root}"] if row.root else []),
        *([f"schedule.max_iters={iterations}"] if iterations else []),
        f"seed={seed}",
        f"hydra.run.dir={run_dir}",
        "progress=false",
    ]
    return command + ["resume=true"] if resume else command


class TrainingFailed(RuntimeError):
    """A job's ``train.py`` ended without a finished run."""


Runner = Callable[[list[str], Path], int]


def run_subprocess(command: list[str], log_path: Path) -> int:
    """Run ``command`` (``python`` = this interpreter, ``train.py`` the repository's) in the current
    folder, so that the run folders land where the table looks for them; its output to ``log_path``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as out:
        return subprocess.call(
            [sys.executable, str(REPO / command[1]), *command[2:]],
            stdout=out,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )


def train_all(cfg: PaperTablesConfig, todo: Sequence[Job], runner: Runner = run_subprocess) -> None:
    """Train every job not finished yet, resuming those with a checkpoint; stop at the first failure."""
    from tqdm import tqdm

    for job in tqdm(todo, desc="paper tables: training", unit="run"):
        if job.finished:
            continue
        log_path = Path(cfg.out_dir) / "logs" / f"{job.run_dir.parent.name}_seed{job.seed}.log"
        command = train_command(
            cfg, job.row, job.seed, job.run_dir, resume=job.resumable, iterations=job.iterations
        )
        status = runner(command, log_path)
        if status != 0 or not job.finished:
            raise TrainingFailed(
                f"{job.run_dir.parent.name} seed {job.seed}: train.py exited with {status} "
                f"without a summary.json; its output: {log_path}"
            )


def evaluate_run(cfg: PaperTablesConfig, job: Job, *, profile: bool) -> dict:
    """The run's test-split entry (``evaluation.pipeline``), cached in ``test.json`` beside the run
    and redone when the run's summary is newer or a profile is asked for and missing."""
    cache = job.run_dir / "test.json"
    summary = job.run_dir / "summary.json"
    if cache.is_file() and cache.stat().st_mtime >= summary.stat().st_mtime:
        entry = read_json(cache)
        if entry.get("params") is not None and (entry["speed"] is not None or not profile):
            return entry
    evaluation = EvaluateConfig(
        checkpoints=[str(job.run_dir)],
        names=[f"{job.run_dir.parent.name} seed {job.seed}"],
        output_dir=str(job.run_dir / "test"),
        device=cfg.device,
        examples=0,
        progress=False,
        profile=ProfileConfig(input_size=list(cfg.profile_input_size), flops=profile, fps=profile),
    )
    entry = run_evaluation(evaluation)["entries"][0]
    entry.pop("confusion_matrix", None)
    write_json(cache, entry)
    return entry


def measures(entry: dict) -> dict[str, float | None]:
    """The six measures of one evaluated run (None where not profiled)."""
    m = entry["metrics"]
    return {
        "overall_accuracy": m["overall_accuracy"],
        "miou": m["miou"],
        "furrow_iou": m.get("furrow_iou"),
        "params": float(entry["params"]),
        "gflops": entry.get("gflops"),
        "fps": (entry.get("speed") or {}).get("fps"),
        **{f"iou_{name}": per["iou"] for name, per in m["per_class"].items()},
    }


def row_statistics(runs: list[dict[str, float | None]]) -> dict[str, dict]:
    """Per measure: mean, sample std (0 for one value) and n over the runs that have it."""
    keys = list(dict.fromkeys(k for run in runs for k in run))
    out = {}
    for key in keys:
        values = np.array([run[key] for run in runs if run.get(key) is not None], float)
        if len(values):
            std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
            out[key] = {"mean": float(values.mean()), "std": std, "n": len(values)}
    return out


def judge_claim(claim: ClaimConfig, stats: dict[str, dict]) -> dict:
    """Each comparison of the claim (row minus other row), what was seen, and whether it holds."""
    mine = stats[claim.row][claim.measure]
    comparisons = []
    for other_name in claim.versus:
        other = stats[other_name][claim.measure]
        diff = mine["mean"] - other["mean"]
        spread = max(mine["std"], other["std"])
        seen = "same" if abs(diff) <= spread else ("higher" if diff > 0 else "lower")
        comparisons.append({"versus": other_name, "difference": diff, "spread": spread, "seen": seen})
    holds = all(c["seen"] == claim.expect for c in comparisons)
    return {**to_plain(claim), "comparisons": comparisons, "holds": holds}


def _cell(stat: dict | None, measure: str) -> str:
    if stat is None:
        return "-"
    if measure == "params":
        return f"{stat['mean'] / 1e6:.2f} M"
    if measure in ("gflops", "fps"):
        return f"{stat['mean']:.1f}"
    text = f"{100 * stat['mean']:.1f}"
    return text + (f" ± {100 * stat['std']:.1f}" if stat["n"] > 1 else "")


def _table(cfg: PaperTablesConfig, table: int, stats: dict[str, dict]) -> list[str]:
    if table not in cfg.tables:
        return [f"Not made by this run (`tables={list(cfg.tables)}`)."]
    return _row_lines([r for r in cfg.made_rows if table in r.tables], stats)


def _real_lines(cfg: PaperTablesConfig, stats: dict[str, dict]) -> list[str]:
    """One table per real-image row (each has its own classes), and the rows not made."""
    lines = []
    for row in cfg.made_real_rows:
        lines += [*_row_lines([row], stats), ""]
    for row in cfg.real_rows:
        if row not in cfg.made_real_rows:
            lines.append(
                f"- Not made: {row.label}: its data folder `{row.root}` is absent (docs/training.md)."
            )
    return lines or ["No real-image rows (`real_rows`)."]


def _row_lines(rows: list[RowConfig], stats: dict[str, dict]) -> list[str]:
    classes = [k[4:] for k in stats[rows[0].name] if k.startswith("iou_")] if rows else []
    head = ["row", "OA %", "mIoU %", *(f"{c} IoU %" for c in classes), "params", "GFLOPs", "FPS", "seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        s = stats[row.name]
        cells = [_cell(s.get(m), m) for m in ("overall_accuracy", "miou")]
        cells += [_cell(s.get(f"iou_{c}"), "iou") for c in classes]
        cells += [_cell(s.get(m), m) for m in ("params", "gflops", "fps")]
        lines.append("| " + " | ".join([row.label, *cells, str(s["miou"]["n"])]) + " |")
    return lines


def _claim_lines(judged: list[dict]) -> list[str]:
    lines = ["| claim | measure | seen (row minus other, spread) | holds on the twin |", "|---|---|---|---|"]
    for c in judged:
        scale, unit = UNITS.get(c["measure"], (100.0, " points"))
        seen = "; ".join(
            f"{x['versus']}: {scale * x['difference']:+.2f}{unit} (± {scale * x['spread']:.2f}), "
            f"{'no difference' if x['seen'] == 'same' else x['seen']}"
            for x in c["comparisons"]
        )
        lines.append(
            f"| {c['text']} | {MEASURE_NAMES[c['measure']]} | {seen} | {'yes' if c['holds'] else 'no'} |"
        )
    return lines


def schedule_check(
    cfg: PaperTablesConfig, per_seed: dict[int, dict], checked: dict[int, dict]
) -> dict | None:
    """The checked row at both schedules over the check's seeds: each measure's mean, and the
    longer schedule minus the table's (None without a check)."""
    if not checked:
        return None
    seeds = list(cfg.schedule_check.seeds)
    short = row_statistics([per_seed[k] for k in seeds])
    long = row_statistics([checked[k] for k in seeds])
    keys = ("overall_accuracy", "miou", "furrow_iou")
    return {
        "row": cfg.schedule_check.row,
        "seeds": seeds,
        "iterations": cfg.schedule_check.iterations,
        "table": {k: short[k]["mean"] for k in keys if k in short},
        "longer": {k: long[k]["mean"] for k in keys if k in long},
        "gain": {k: long[k]["mean"] - short[k]["mean"] for k in keys if k in short and k in long},
    }


def _check_lines(cfg: PaperTablesConfig, check: dict | None, summaries: dict) -> list[str]:
    if check is None:
        return ["No check made (`schedule_check.row` names no row of this run's tables)."]
    row = cfg.checked_row
    minutes = {name: np.mean([s["wall_time_s"] for s in summaries[name]]) / 60 for name in summaries}
    iterations = {name: sorted({s["iterations"] for s in summaries[name]}) for name in summaries}
    long_name = f"{row.name}.{check['iterations']}it"
    lines = [
        f"{row.label}, trained again {check['iterations']} iterations with seeds {check['seeds']}, against "
        "the same seeds' runs of the table (mean over those seeds, per cent):",
        "",
        "| schedule | iterations | OA % | mIoU % | furrow IoU % | training wall time per seed (min) |",
        "|---|---|---|---|---|---|",
    ]
    for label, name, values in (
        ("the table's", row.name, check["table"]),
        ("longer", long_name, check["longer"]),
    ):
        cells = [
            f"{100 * values[k]:.1f}" if k in values else "-"
            for k in ("overall_accuracy", "miou", "furrow_iou")
        ]
        its = ", ".join(map(str, iterations[name]))
        lines.append(f"| {label} | {its} | {' | '.join(cells)} | {minutes[name]:.1f} |")
    gain = "; ".join(f"{MEASURE_NAMES[k]} {100 * v:+.1f} points" for k, v in check["gain"].items())
    command = train_command(
        cfg, row, "K", Path(cfg.out_dir) / "runs" / long_name / "seedK", iterations=check["iterations"]
    )
    return [*lines, "", f"What the table's schedule gives up: {gain}. Made by `{' '.join(command)}`."]


def results_page(
    cfg: PaperTablesConfig,
    stats: dict[str, dict],
    judged: list[dict],
    summaries: dict,
    command: str,
    check: dict | None = None,
) -> str:
    """docs/results.md: both tables, the claims, the command of every row, the cost."""
    one = jobs(cfg)[0]
    lines = [
        "# Results: the paper's Tables 1, 2 and 4 on the twin",
        "",
        "Written by `python -m benchmarks.paper_tables` (conf/paper_tables.yaml): every number here comes "
        "from that one command; change the YAML or the command line, not this page. This page: "
        f"`{command}`.",
        "",
        f"Each row is trained with each seed {list(cfg.seeds)} by `train.py experiment={cfg.experiment}` on "
        "train.py's data set (the twin's grouped split unless `train_overrides` name another), evaluated on "
        "its test split against its labels (the twin's true labels). Cells: mean ± sample standard deviation "
        "over the seeds, in per cent. Params, GFLOPs and FPS: the first seed's network at "
        f"{cfg.profile_input_size[1]} x {cfg.profile_input_size[0]}, batch 1, on the evaluation device.",
        "",
        f"Machine: {machine_line()}.",
        "",
        "## Tables 1 and 2: the loss (SegFormer-B0)",
        "",
        *_table(cfg, 1, stats),
        "",
        "## Table 4: the networks",
        "",
        *_table(cfg, 4, stats),
        "",
        "## The paper's claims",
        "",
        "A difference no larger than the larger seed spread (standard deviation) of its two rows is "
        "reported as no difference.",
        "",
        *_claim_lines(judged),
        "",
        *[
            f"- Not judged (its rows are not made by `tables={list(cfg.tables)}`): {c.text}."
            for c in cfg.claims
            if c not in cfg.made_claims
        ],
        "",
        "## Real images",
        "",
        "Rows trained and evaluated in the same way on real data sets with their own class tables, "
        "against their own test labels.",
        "",
        *_real_lines(cfg, stats),
        "",
        "## What the CPU schedule costs",
        "",
        *_check_lines(cfg, check, summaries),
        "",
        "## How each row was made",
        "",
        "| row | train.py (per seed) | iterations | training wall time per seed (min) |",
        "|---|---|---|---|",
    ]
    for row in [*cfg.made_rows, *cfg.made_real_rows]:
        command = train_command(cfg, row, "K", Path(cfg.out_dir) / "runs" / row.name / "seedK")
        minutes = [s["wall_time_s"] / 60 for s in summaries[row.name]]
        iterations = sorted({s["iterations"] for s in summaries[row.name]})
        lines.append(
            f"| {row.label} | `{' '.join(command)}` | {', '.join(map(str, iterations))} | "
            f"{np.mean(minutes):.1f} (over {len(minutes)}) |"
        )
    lines += [
        "",
        f"A run's test metrics alone: `python evaluate.py checkpoints=[{one.run_dir}]`. Every run's entry "
        f"is cached in `{Path(cfg.out_dir) / 'runs'}/<row>/seed<k>/test.json`, the page's numbers in "
        f"`{Path(cfg.out_dir) / 'results.json'}`.",
        "",
    ]
    return "\n".join(lines)


def run(cfg: PaperTablesConfig, runner: Runner = run_subprocess, *, command: str = PROG) -> dict:
    """Train what is missing, evaluate every run, write results.json and the results page."""
    todo = jobs(cfg) + jobs(cfg, cfg.made_real_rows)
    longer = check_jobs(cfg)
    train_all(cfg, [*todo, *longer], runner)
    per_row: dict[str, dict[int, dict]] = {r.name: {} for r in [*cfg.made_rows, *cfg.made_real_rows]}
    summaries: dict[str, list] = {}
    for job in todo:
        first = job.seed == cfg.seeds[0]
        per_row[job.row.name][job.seed] = measures(evaluate_run(cfg, job, profile=first))
    checked = {job.seed: measures(evaluate_run(cfg, job, profile=False)) for job in longer}
    for job in [*todo, *longer]:
        summaries.setdefault(job.run_dir.parent.name, []).append(read_json(job.run_dir / "summary.json"))
    stats = {name: row_statistics(list(runs.values())) for name, runs in per_row.items()}
    judged = [judge_claim(c, stats) for c in cfg.made_claims]
    check = schedule_check(cfg, per_row[cfg.checked_row.name], checked) if longer else None
    result = {
        "config": to_plain(cfg),
        "machine": machine_line(),
        "rows": stats,
        "claims": judged,
        "schedule_check": check,
        "runs": {name: list(runs.values()) for name, runs in per_row.items()},
    }
    write_json(Path(cfg.out_dir) / "results.json", result)
    write_text(cfg.results, results_page(cfg, stats, judged, summaries, command, check))
    return result


def main() -> None:
    from omegaconf import DictConfig

    from core.cli import NOT_DONE, fail, hydra_main
    from core.config import to_typed

    @hydra_main(PROG, "paper_tables")
    def app(cfg: DictConfig) -> None:
        typed = to_typed(cfg, PaperTablesConfig)
        try:
            result = run(typed, command=" ".join([PROG, *map(shlex.quote, sys.argv[1:])]))
        except TrainingFailed as err:  # the finished runs are kept; the next call resumes
            fail(PROG, err, NOT_DONE)
        held = sum(c["holds"] for c in result["claims"])
        print(
            f"python -m benchmarks.paper_tables: {held} of {len(result['claims'])} claims hold; "
            f"wrote {typed.results} and {Path(typed.out_dir) / 'results.json'}"
        )

    app()


if __name__ == "__main__":
    main()
