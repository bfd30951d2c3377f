"""``thomas-env train``: trains from an INTERACTION-layout folder, writes a resumable checkpoint,
prints one JSON object with --json, validates per epoch, refuses unknown predictors."""

from __future__ import annotations

import json

import pytest
import torch

from thomas_env.cli import main
from thomas_env.commands.train import TRAINERS, get_trainer, register_trainer
from thomas_env.data import write_case_file, write_osm
from thomas_env.errors import ConfigError
from thomas_env.testing import synthetic_scene

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("interaction")
    scenes = [synthetic_scene(num_agents=4, seed=i) for i in range(5)]
    (root / "maps").mkdir()
    (root / "train").mkdir()
    (root / "val").mkdir()
    write_osm(scenes[0].lanes, root / "maps" / "synthetic.osm")
    write_case_file(scenes[:3], root / "train" / "synthetic_train.csv", kind="train")
    write_case_file(scenes[3:], root / "val" / "synthetic_val.csv", kind="val")
    return root


def test_train_writes_a_resumable_checkpoint_and_one_json_object(data_root, tmp_path, capsys):
    out = tmp_path / "thomas.pt"
    args = ["train", "--predictor", "thomas-v0", "--data", str(data_root), "--epochs", "1",
            "--out", str(out), "--seed", "1", "--threads", "1", "--quiet", "--json"]
    assert main(args) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)  # exactly one JSON object on stdout
    assert summary["epochs"] == 1 and summary["train_scenes"] == 3
    assert summary["val_scenes"] == 2
    assert "val_minSFDE" in summary["final"] and "val_cSMR" in summary["final"]
    assert "epoch 1" in captured.err  # per-epoch log on stderr
    ck = torch.load(out, weights_only=True)
    assert ck["arch"] == "thomas" and ck["train_state"]["epoch"] == 1
    assert "thomas-env train --predictor thomas-v0" in ck["meta"]["command"]
    # resume to two epochs
    assert main(args[:6] + ["2", "--out", str(out), "--resume", str(out), "--threads", "1",
                            "--quiet", "--json", "--no-val"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["epochs"] == 2
    assert torch.load(out, weights_only=True)["train_state"]["epoch"] == 2
    # the checkpoint is usable by the plugin
    from predictors.thomas import ThomasPredictor
    from thomas_env.testing import check_predictor

    check_predictor(ThomasPredictor(checkpoint=out))


def test_train_without_a_val_split_notes_it(data_root, tmp_path, capsys):
    only_train = tmp_path / "root"
    (only_train / "train").mkdir(parents=True)
    (only_train / "maps").mkdir()
    for sub in ("train", "maps"):
        for f in (data_root / sub).iterdir():
            (only_train / sub / f.name).write_bytes(f.read_bytes())
    assert main(["train", "--predictor", "thomas-v0", "--data", str(only_train), "--epochs",
                 "1", "--threads", "1", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert "no validation data" in captured.err
    assert "thomas-v0: 1 epochs" in captured.out



def test_train_never_validates_on_its_training_files_unasked(data_root, tmp_path, capsys):
    """A single case file (likewise recorded track files) has no split: its 'val' split is the
    training file, so train leaves validation out, saying so; --val-data naming the same
    data validates, with a warning that the figures are not held out."""
    case_file = data_root / "train" / "synthetic_train.csv"
    args = ["train", "--predictor", "scalar-marginal-v0", "--data", str(case_file), "--epochs",
            "1", "--threads", "1", "--quiet", "--json", "--out", str(tmp_path / "m.pt")]
    assert main(args) == 0
    captured = capsys.readouterr()
    assert "has no separate 'val' split" in captured.err
    assert json.loads(captured.out)["val_scenes"] == 0
    assert main(args + ["--val-data", str(case_file)]) == 0
    captured = capsys.readouterr()
    assert "shares 1 file(s) with the training data" in captured.err
    assert json.loads(captured.out)["val_scenes"] == 3
    # a root with split folders validates on its val split, without a note
    assert main(args[:4] + [str(data_root)] + args[5:]) == 0
    captured = capsys.readouterr()
    assert "no separate" not in captured.err and "shares" not in captured.err
    assert json.loads(captured.out)["val_scenes"] == 2


def test_train_json_is_strict_and_counts_the_scenes_validated(data_root, tmp_path, capsys):
    """--json held NaN (not JSON) for a metric without a value, and val_scenes counted the
    scenes loaded rather than the --max-val-scenes validated."""
    args = ["train", "--predictor", "scalar-marginal-v0", "--data", str(data_root), "--epochs",
            "1", "--threads", "1", "--quiet", "--json", "--max-val-scenes", "1",
            "--out", str(tmp_path / "m.pt")]
    assert main(args) == 0
    out = capsys.readouterr().out
    summary = json.loads(out, parse_constant=lambda c: pytest.fail(f"{c} in --json"))
    assert summary["val_scenes"] == 1 and summary["final"]["val_cases"] == 1
    assert summary["final"]["val_EgoCollisionRate"] is None


def test_resume_notes_what_changes_the_run(data_root, tmp_path, capsys):
    """A resumed run notes a changed seed, batch, split of the step's batch (processes x
    --accumulate: the same product is the same run, so one process with --accumulate 2 after
    two processes is not noted) and number of training scenes; it noted only a changed
    number of processes, even where the run was the same."""
    out = tmp_path / "m.pt"
    base = ["train", "-p", "scalar-marginal-v0", "--data", str(data_root), "--threads", "1",
            "--quiet", "--no-val", "--batch-size", "2"]
    assert main(base + ["--epochs", "1", "--out", str(out), "--accumulate", "2"]) == 0
    capsys.readouterr()
    ck = torch.load(out, weights_only=True)
    assert ck["meta"]["train_scenes"] == 3 and ck["meta"]["accumulate"] == 2
    # the same run continued: no note
    assert main(base + ["--epochs", "2", "--out", str(tmp_path / "same.pt"), "--resume",
                        str(out), "--accumulate", "2"]) == 0
    assert "note: resumed" not in capsys.readouterr().err
    # everything changed
    assert main(base[:-1] + ["3", "--epochs", "2", "--out", str(tmp_path / "other.pt"),
                             "--resume", str(out), "--seed", "5", "--max-scenes", "2"]) == 0
    err = capsys.readouterr().err
    assert "note: resumed with seed 5, the run so far had 0" in err
    assert "batch_size 3, the run so far had 2" in err
    assert "1 part(s) per step (processes x --accumulate), the run so far had 2" in err
    assert "2 training scenes, the run so far had 3" in err
    # another split: noted (only the number of scenes was compared)
    assert main(base + ["--epochs", "2", "--out", str(tmp_path / "val.pt"), "--resume",
                        str(out), "--accumulate", "2", "--split", "val"]) == 0
    assert "note: resumed with split val, the run so far had train" in capsys.readouterr().err

@pytest.mark.parametrize("local_world, expected", [(None, 8), ("2", 4), ("16", 1)])
def test_default_threads_split_the_cores_between_a_nodes_processes(
        data_root, tmp_path, capsys, monkeypatch, local_world, expected):
    """--threads defaulted to 2 per process whatever the machine: two torchrun processes on 2
    cores ran 4 threads. It is now (cores - 1) // LOCAL_WORLD_SIZE, 1 to 8, as evaluate's;
    the number used is recorded in the checkpoint's command and train_config."""
    monkeypatch.setattr("thomas_env.threads.available_cores", lambda: 9)
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    if local_world is not None:  # WORLD_SIZE stays unset: this process trains alone
        monkeypatch.setenv("LOCAL_WORLD_SIZE", local_world)
    out = tmp_path / "m.pt"
    assert main(["train", "-p", "scalar-marginal-v0", "--data", str(data_root), "--epochs",
                 "1", "--quiet", "--no-val", "--out", str(out)]) == 0
    ck = torch.load(out, weights_only=True)
    assert ck["meta"]["train_config"]["threads"] == expected
    assert f"--threads {expected}" in ck["meta"]["command"]
    capsys.readouterr()
    assert main(["train", "-p", "scalar-marginal-v0", "--data", str(data_root), "--threads",
                 "-1"]) == 2
    assert "threads must be a positive integer" in capsys.readouterr().err


def test_max_scenes_notes_when_it_reads_fewer_files_than_the_split_has(tmp_path, capsys):
    """--max-scenes M keeps the first M scenes in file order (one INTERACTION file per
    location): a quick run read one location without a word."""
    root = tmp_path / "two"
    (root / "train").mkdir(parents=True)
    (root / "maps").mkdir()
    scenes = [synthetic_scene(num_agents=3, seed=i) for i in range(4)]
    write_osm(scenes[0].lanes, root / "maps" / "synthetic.osm")
    write_osm(scenes[0].lanes, root / "maps" / "other.osm")
    write_case_file(scenes[:2], root / "train" / "synthetic_train.csv", kind="train")
    write_case_file(scenes[2:], root / "train" / "other_train.csv", kind="train")
    base = ["train", "-p", "scalar-marginal-v0", "--data", str(root), "--epochs", "1",
            "--threads", "1", "--quiet", "--no-val"]
    assert main(base + ["--max-scenes", "2"]) == 0
    err = capsys.readouterr().err
    assert "note: --max-scenes 2 takes the first 2 scenes in file order: they come from 1 of " \
           "the split's 2 files (other_train.csv)" in err
    for enough in (["--max-scenes", "3"], []):  # both files read: no note
        assert main(base + enough) == 0
        assert "--max-scenes" not in capsys.readouterr().err
    # the same with --data naming the split folder itself (it said nothing)
    flat = ["--data", str(root / "train")]
    assert main(base[:3] + flat + base[5:] + ["--max-scenes", "2"]) == 0
    assert "they come from 1 of the split's 2 files (other_train.csv)" in capsys.readouterr().err
    # the same from a feature cache of that root: by scenario (the cache's scene ids)
    cache = tmp_path / "cache"
    assert main(["preprocess", "--data", str(root), "--split", "train", "--out", str(cache),
                 "--quiet"]) == 0
    capsys.readouterr()
    tbase = ["train", "-p", "thomas-v0", "--cache", str(cache), "--epochs", "1", "--threads",
             "1", "--quiet", "--no-val"]
    assert main(tbase + ["--max-scenes", "2"]) == 0
    err = capsys.readouterr().err
    assert "note: --max-scenes 2 takes the first 2 scenes of the cache: they come from 1 of " \
           "its 2 scenarios" in err
    assert main(tbase + ["--max-scenes", "3"]) == 0
    assert "--max-scenes" not in capsys.readouterr().err


def test_cached_scenes_note_leaves_one_scene_per_scenario_alone():
    from thomas_env.commands.train import first_cached_scenes_note

    every = [f"{s}/{c}" for s in ("A", "B") for c in range(3)]
    assert "1 of its 2 scenarios (A)" in first_cached_scenes_note(every[:2], every, 2)
    assert first_cached_scenes_note(every[:4], every, 4) is None  # both scenarios
    assert first_cached_scenes_note(every, every, 6) is None  # the whole cache
    av2 = [f"{uuid}/0" for uuid in ("0a1", "0b2", "0c3")]  # Argoverse 2: one per scenario
    assert first_cached_scenes_note(av2[:1], av2, 1) is None


def test_unknown_predictor_and_bad_epochs_exit_2(data_root, capsys):
    assert main(["train", "--predictor", "nope-v0", "--data", str(data_root)]) == 2
    assert "no trainer for predictor 'nope-v0'" in capsys.readouterr().err
    assert main(["train", "--predictor", "thomas-v0", "--data", str(data_root),
                 "--epochs", "0"]) == 2
    assert "--epochs must be >= 1" in capsys.readouterr().err


def test_trainer_registry():
    assert TRAINERS["thomas-marginal-v0"] == TRAINERS["thomas-v0"]
    assert callable(get_trainer("thomas-v0"))
    register_trainer("my-model-v0", "predictors.thomas.train:train")
    assert get_trainer("my-model-v0") is get_trainer("thomas-v0")
    with pytest.raises(ConfigError, match="already registered"):
        register_trainer("my-model-v0", "other.module:train")
    with pytest.raises(ConfigError, match="module:function"):
        register_trainer("x-v0", "no_colon")
    del TRAINERS["my-model-v0"]


def test_an_out_that_cannot_take_the_checkpoint_fails_before_training(data_root, tmp_path,
                                                                      capsys, monkeypatch):
    """--out was first written after an epoch: a folder or a path under a file failed then
    ("adir.tmp: Is a directory"), with a stray .tmp left behind."""
    import thomas_env.commands.train as train_mod

    def no_training(*a, **k):
        raise AssertionError("trained before checking --out")

    monkeypatch.setattr(train_mod, "get_trainer", lambda pid: no_training)
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    for out, say in ((tmp_path / "adir", "is a folder; give the checkpoint's file name"),
                     (tmp_path / "afile" / "m.pt", "afile is a file, not a folder")):
        assert main(["train", "-p", "scalar-marginal-v0", "--data", str(data_root),
                     "--epochs", "1", "--quiet", "--no-val", "--out", str(out)]) == 2
        assert say in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile"]


def test_resume_keeps_the_runs_epochs_and_says_when_there_is_nothing_to_train(
        data_root, tmp_path, capsys):
    """--resume without --epochs ran the trainer's default (16) on another learning-rate
    schedule, without a word; a finished run resumed trained nothing, wrote no --out and
    said nothing."""
    base = ["train", "-p", "scalar-marginal-v0", "--data", str(data_root), "--threads", "1",
            "--quiet", "--no-val"]
    assert main(base + ["--epochs", "3", "--out", str(tmp_path / "run{epoch}.pt")]) == 0
    capsys.readouterr()
    full = torch.load(tmp_path / "run3.pt", weights_only=True)
    # the run killed after epoch 1, resumed as it was
    assert main(base + ["--resume", str(tmp_path / "run1.pt"), "--out",
                        str(tmp_path / "r.pt")]) == 0
    assert "note:" not in capsys.readouterr().err
    got = torch.load(tmp_path / "r.pt", weights_only=True)
    assert got["meta"]["epochs"] == 3
    for k, v in full["state_dict"].items():
        assert torch.equal(v, got["state_dict"][k]), k
    # a longer run whose schedule differs over the epochs done is noted
    assert main(base + ["--resume", str(tmp_path / "run2.pt"), "--epochs", "8", "--out",
                        str(tmp_path / "long.pt")]) == 0
    assert "8 epochs, whose learning-rate schedule differs over the 2 epoch(s) done; the " \
           "run so far had 3" in capsys.readouterr().err
    # a finished run: nothing to train, --out written as it is
    assert main(base + ["--resume", str(tmp_path / "run3.pt"), "--out",
                        str(tmp_path / "done.pt")]) == 0
    assert "has trained 3 epoch(s), and this run asks for 3: nothing to train" in \
        capsys.readouterr().err
    assert (tmp_path / "done.pt").read_bytes() == (tmp_path / "run3.pt").read_bytes()
    # the same through the Python API, into a folder that does not exist yet
    from thomas_env.commands.train import get_trainer
    from thomas_env.data import load_scenes

    fn = get_trainer("scalar-marginal-v0")
    res = fn(load_scenes(data_root, split="train"), val_scenes=None, epochs=3,
             out=tmp_path / "new" / "x.pt", resume=str(tmp_path / "run3.pt"), seed=0,
             threads=1, progress=False)
    assert (tmp_path / "new" / "x.pt").read_bytes() == (tmp_path / "run3.pt").read_bytes()
    assert res["checkpoint"] == str(tmp_path / "new" / "x.pt")


def test_training_an_id_that_shares_its_model_says_so(data_root, tmp_path, capsys):
    """train -p thomas-marginal-v0 trains (and validates) thomas-v0's model, and its JSON and
    checkpoint say thomas-v0, without a word."""
    assert main(["train", "-p", "thomas-marginal-v0", "--data", str(data_root), "--epochs",
                 "1", "--threads", "1", "--quiet", "--no-val", "--max-scenes", "2",
                 "--out", str(tmp_path / "m.pt")]) == 0
    assert "note: thomas-marginal-v0 is trained as thomas-v0 (one model serves both)" in \
        capsys.readouterr().err


def test_a_val_split_asked_for_by_name_must_exist_and_be_held_out(data_root, capsys):
    """--val-split vall (a typo) trained without validation after a note; --val-split train
    (the training split) said the data had "no separate 'train' split (recorded track
    files ...)"."""
    base = ["train", "-p", "scalar-marginal-v0", "--data", str(data_root), "--epochs", "1",
            "--threads", "1", "--quiet"]
    assert main(base + ["--val-split", "vall"]) == 2
    assert "vall" in capsys.readouterr().err
    assert main(base + ["--val-split", "train"]) == 2
    assert "--val-split train is the training split" in capsys.readouterr().err


def test_workers_for_a_trainer_that_builds_its_own_batches_are_refused(data_root, capsys):
    """thomas-conditional-v0 trains through fit without feature samples: --workers was
    silently ignored."""
    assert main(["train", "-p", "thomas-conditional-v0", "--data", str(data_root), "--epochs",
                 "1", "--threads", "1", "--quiet", "--no-val", "--workers", "1"]) == 2
    assert "builds its batches itself, without DataLoader workers" in capsys.readouterr().err


def test_the_learned_sampler_trains_on_the_backbone_given(data_root, tmp_path, capsys):
    """heatmap-learned-* always copied the shipped thomas-v0 backbone (trained on the bundled
    scenes): a Table 2 comparison on one's own data was not possible from the command line."""
    th = tmp_path / "thomas.pt"
    common = ["--data", str(data_root), "--epochs", "1", "--threads", "1", "--quiet",
              "--no-val", "--max-scenes", "2"]
    assert main(["train", "-p", "thomas-v0", *common, "--out", str(th)]) == 0
    capsys.readouterr()
    out = tmp_path / "hl.pt"
    assert main(["train", "-p", "heatmap-learned-joint-v0", *common, "--out", str(out)]) == 0
    assert "pass --backbone CKPT" in capsys.readouterr().err
    assert main(["train", "-p", "heatmap-learned-joint-v0", *common, "--backbone", str(th),
                 "--out", str(out)]) == 0
    mine = torch.load(th, weights_only=True)["state_dict"]
    got = torch.load(out, weights_only=True)
    assert got["meta"]["thomas_checkpoint"] == str(th)
    frozen = {k[len("thomas."):]: v for k, v in got["state_dict"].items()
              if k.startswith("thomas.")}
    assert frozen and all(torch.equal(v, mine[k]) for k, v in frozen.items())
    assert main(["train", "-p", "scalar-joint-v0", *common, "--backbone", str(th)]) == 2
    assert "trains no frozen THOMAS backbone" in capsys.readouterr().err
