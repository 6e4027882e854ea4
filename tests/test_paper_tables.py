"""benchmarks.paper_tables: seed statistics and claims by hand, the YAML composes, a tiny table
trained end to end through train.py, and a killed table resuming only what is missing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hydra import compose, initialize_config_dir
from seg_data import write_folder_dataset

from benchmarks.paper_tables import (
    ClaimConfig,
    PaperTablesConfig,
    RowConfig,
    ScheduleCheckConfig,
    TrainingFailed,
    check_jobs,
    jobs,
    judge_claim,
    row_statistics,
    run,
    run_subprocess,
    train_command,
)
from core.config import CONF_DIR, ConfigError, to_typed
from core.io import read_json
from engine.config import TrainConfig


def test_row_statistics_are_the_mean_and_sample_std_over_seeds() -> None:
    stats = row_statistics(
        [{"miou": 0.5, "fps": 10.0}, {"miou": 0.7, "fps": None}, {"miou": 0.6, "fps": None}]
    )
    assert stats["miou"]["mean"] == pytest.approx(0.6)
    assert stats["miou"]["std"] == pytest.approx(0.1)  # sqrt(((-0.1)^2 + 0.1^2 + 0) / 2)
    assert stats["fps"] == {"mean": 10.0, "std": 0.0, "n": 1}  # profiled on the first seed only


def test_a_difference_within_the_seed_spread_is_no_difference() -> None:
    stats = {
        "a": {"miou": {"mean": 0.80, "std": 0.02, "n": 3}},
        "b": {"miou": {"mean": 0.79, "std": 0.01, "n": 3}},  # 0.01 apart: within a's 0.02
        "c": {"miou": {"mean": 0.70, "std": 0.01, "n": 3}},  # 0.10 apart
    }
    same = judge_claim(ClaimConfig("a matches b", "a", ["b"], "miou", "same"), stats)
    assert same["holds"] and same["comparisons"][0]["seen"] == "same"
    assert same["comparisons"][0]["difference"] == pytest.approx(0.01)
    assert same["comparisons"][0]["spread"] == pytest.approx(0.02)
    higher = judge_claim(ClaimConfig("a beats b and c", "a", ["b", "c"], "miou", "higher"), stats)
    assert not higher["holds"]  # it beats c, but not b beyond the spread
    assert [c["seen"] for c in higher["comparisons"]] == ["same", "higher"]
    assert judge_claim(ClaimConfig("c is below a", "c", ["a"], "miou", "lower"), stats)["holds"]


def _config(**overrides) -> PaperTablesConfig:
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        cfg = compose("paper_tables", overrides=[f"{k}={v}" for k, v in overrides.items()])
    return to_typed(cfg, PaperTablesConfig)


def test_the_yaml_composes_and_every_row_is_a_valid_training_config(tmp_path: Path) -> None:
    cfg = _config()
    values = yaml.safe_load((Path(CONF_DIR) / "paper_tables.yaml").read_text())
    for key in (
        "experiment",
        "seeds",
        "train_overrides",
        "out_dir",
        "results",
        "device",
        "profile_input_size",
    ):
        assert values[key] == getattr(PaperTablesConfig(rows=cfg.rows), key), key  # one value in both places
    assert {r.name for r in cfg.rows if 4 in r.tables} >= {"CE", "WCE+Dice", "PSPNet", "DeepLabV3+", "Swin-T"}
    assert len(jobs(cfg)) == 3 * len(cfg.rows)
    assert [(j.row.name, j.seed, j.iterations) for j in check_jobs(cfg)] == [("WCE+Dice", 0, 1280)]
    for experiment in ("table_cpu", "paper"):
        cfg.experiment = experiment
        for row in [*cfg.rows, *cfg.real_rows]:
            command = train_command(cfg, row, 0, tmp_path / "run")
            assert command[:2] == ["python", "train.py"] and command[-1] == "progress=false"
            overrides = [o for o in command[2:] if not o.startswith("hydra.")]
            with initialize_config_dir(CONF_DIR, version_base="1.3"):
                typed = to_typed(compose("train", overrides=[*overrides, f"run_dir={tmp_path}"]), TrainConfig)
            if row.name == "CE":
                assert (typed.loss.alpha, typed.loss.class_weights) == (1.0, "none")
            if row.name == "WCE+Dice":
                assert (typed.loss.alpha, typed.loss.class_weights) == (0.7, "inverse_frequency")
            if row.name == "CWFID":  # its own class table and folder, whatever train_overrides say
                assert typed.dataset.classes.names == ["soil", "crop", "weed"]
                assert typed.dataset.root == "data/cwfid"
            elif experiment == "table_cpu":
                assert typed.schedule.max_iters == 200 and typed.dataset.input_size == [128, 192]


def test_tables_pick_the_rows_trained_and_the_claims_judged() -> None:
    cfg = _config(tables="[1]")
    assert {j.row.name for j in jobs(cfg)} == {"CE", "Dice", "WCE+Dice", "sqrtWCE+Dice"}
    assert [c.versus for c in cfg.made_claims] == [["CE"], ["Dice"]]  # the loss claims only
    assert {r.name for r in _config(tables="[4]").made_rows} == {
        "CE",
        "WCE+Dice",
        "PSPNet",
        "DeepLabV3+",
        "Swin-T",
    }


def test_bad_rows_and_claims_name_the_key() -> None:
    row = RowConfig("a", "A", [])
    with pytest.raises(ConfigError, match="^rows.name:"):
        RowConfig("a b", "A", [])
    with pytest.raises(ConfigError, match="^claims:"):
        PaperTablesConfig(rows=[row], claims=[ClaimConfig("x", "a", ["b"], "miou", "same")])
    with pytest.raises(ConfigError, match="^claims.measure:"):
        ClaimConfig("x", "a", ["a"], "speed", "same")
    with pytest.raises(ConfigError, match="^seeds:"):
        PaperTablesConfig(rows=[row], seeds=[1, 1])
    with pytest.raises(ConfigError, match="^tables:"):
        PaperTablesConfig(rows=[row], tables=[2])
    with pytest.raises(ConfigError, match="^schedule_check.row:"):
        PaperTablesConfig(rows=[row], schedule_check=ScheduleCheckConfig(row="b"))
    with pytest.raises(ConfigError, match="^schedule_check.seeds:"):
        PaperTablesConfig(rows=[row], schedule_check=ScheduleCheckConfig(row="a", seeds=[5]))
    with pytest.raises(ConfigError, match="^schedule_check.iterations:"):
        ScheduleCheckConfig(row="a", iterations=0)
    with pytest.raises(ConfigError, match="^real_rows.root:"):
        PaperTablesConfig(rows=[row], real_rows=[RowConfig("r", "R", [])])
    with pytest.raises(ConfigError, match="^rows.name:"):
        PaperTablesConfig(rows=[row], real_rows=[RowConfig("a", "A again", [], root="x")])


TINY_NET = [
    "+model.options.hidden_sizes=[8,16,16,16]",
    "+model.options.depths=[1,1,1,1]",
    "+model.options.num_attention_heads=[1,1,1,1]",
    "+model.options.decoder_hidden_size=16",
]


@pytest.fixture(scope="module")
def tiny_table(tmp_path_factory) -> PaperTablesConfig:
    tmp = tmp_path_factory.mktemp("tables")
    data = write_folder_dataset(tmp / "data", {"train": 4, "val": 2, "test": 2}, size=(40, 40))
    train = [
        "dataset=folder",
        f"dataset.root={data}",
        "dataset.input_size=[32,32]",
        "dataset.num_workers=0",
        *TINY_NET,
        "schedule.max_iters=2",
        "schedule.warmup_iters=1",
        "batch_size=2",
        "val_every=1",
        "checkpoint_every=1",
        "device=cpu",
    ]
    return PaperTablesConfig(
        experiment="cpu",
        seeds=[0, 1],
        train_overrides=train,
        out_dir=str(tmp / "out"),
        results=str(tmp / "results.md"),
        device="cpu",
        profile_input_size=[32, 32],
        rows=[
            RowConfig("CE", "tiny, CE", ["loss=ce"], [1, 4]),
            RowConfig("Dice", "tiny, Dice", ["loss=dice"], [1]),
        ],
        claims=[ClaimConfig("CE matches Dice", "CE", ["Dice"], "miou", "same")],
        schedule_check=ScheduleCheckConfig(row="Dice", iterations=3, seeds=[1]),
        real_rows=[  # the same tiny set as a "real" one, and one whose folder is absent
            RowConfig("Real", "tiny, real", [], root=str(data)),
            RowConfig("Absent", "tiny, absent", [], root=str(tmp / "absent")),
        ],
    )


def test_a_tiny_table_trains_evaluates_and_resumes_only_what_is_missing(
    tiny_table: PaperTablesConfig,
) -> None:
    commands: list[list[str]] = []

    def runner(command: list[str], log: Path) -> int:
        commands.append(command)
        return run_subprocess(command, log)

    result = run(tiny_table, runner)
    assert len(commands) == 7 and not any("resume=true" in c for c in commands)
    real = [c for c in commands if "hydra.run.dir" in c[-2] and "/Real/" in c[-2]]
    assert (
        len(real) == 2 and real[0][-4] == f"dataset.root={tiny_table.real_rows[0].root}"
    )  # after train_overrides
    assert "Absent" not in " ".join(" ".join(c) for c in commands)
    # the schedule check: Dice seed 1 again, 3 iterations after the table's own 2, seed for seed
    assert commands[-1][-4:-1] == [
        "schedule.max_iters=3",
        "seed=1",
        f"hydra.run.dir={check_jobs(tiny_table)[0].run_dir}",
    ]
    longer = read_json(check_jobs(tiny_table)[0].run_dir / "summary.json")
    assert longer["iterations"] == 3
    short = read_json(jobs(tiny_table)[3].run_dir / "test.json")["metrics"]
    check = result["schedule_check"]
    assert check["table"]["miou"] == pytest.approx(short["miou"])  # seed 1 only, not the row's mean
    long_miou = read_json(check_jobs(tiny_table)[0].run_dir / "test.json")["metrics"]["miou"]
    assert check["gain"]["miou"] == pytest.approx(long_miou - short["miou"])
    page = Path(tiny_table.results).read_text()
    assert "tiny, CE" in page and "tiny, Dice" in page and "CE matches Dice" in page
    assert "python train.py experiment=cpu loss=ce" in page
    assert "## What the CPU schedule costs" in page and "tiny, Dice, trained again 3 iterations" in page
    real_section = page.split("## Real images")[1].split("## What the CPU")[0]
    assert "| tiny, real |" in real_section and "Not made: tiny, absent" in real_section
    assert result["rows"]["Real"]["miou"]["n"] == 2
    for row in tiny_table.rows:  # the statistics are those of the runs' cached test metrics
        entries = [read_json(j.run_dir / "test.json") for j in jobs(tiny_table) if j.row is row]
        mious = [e["metrics"]["miou"] for e in entries]
        assert result["rows"][row.name]["miou"]["mean"] == pytest.approx(np.mean(mious))
        assert result["rows"][row.name]["miou"]["std"] == pytest.approx(np.std(mious, ddof=1))
        assert entries[0]["speed"] is not None and entries[1]["speed"] is None  # FPS: first seed only
    assert read_json(Path(tiny_table.out_dir) / "results.json")["claims"] == result["claims"]
    trained = {j.row.name: read_json(j.run_dir / "summary.json")["config"]["loss"] for j in jobs(tiny_table)}
    assert (trained["CE"]["alpha"], trained["Dice"]["alpha"]) == (1.0, 0.0)  # each row's own loss

    # killed after its last checkpoint of one run: only that run trains again, and it resumes
    killed = jobs(tiny_table)[3]
    (killed.run_dir / "summary.json").unlink()
    kept = {j.run_dir: (j.run_dir / "test.json").stat().st_mtime for j in jobs(tiny_table)[:3]}
    commands.clear()
    run(tiny_table, runner)
    assert len(commands) == 1 and commands[0][-1] == "resume=true" and f"seed={killed.seed}" in commands[0]
    assert {j.run_dir: (j.run_dir / "test.json").stat().st_mtime for j in jobs(tiny_table)[:3]} == kept


def test_a_failed_training_names_the_run_and_its_log(tiny_table: PaperTablesConfig, tmp_path: Path) -> None:
    cfg = PaperTablesConfig(**{**tiny_table.__dict__, "out_dir": str(tmp_path / "out")})
    with pytest.raises(TrainingFailed, match=r"^CE seed 0: train.py exited with 1 .*CE_seed0.log"):
        run(cfg, lambda command, log: 1)
