"""`dvrk-sf adl list|show|plot` and `dvrk-sf bench adl`, run through the real command-line dispatcher."""

import json
import subprocess
import sys

import numpy as np
import pytest

from diagrams.cli import main
from diagrams.plots_adl import normalised_path
from sf_policy.adl import builtin_dataset, write_dim


def test_sf_policy_adl_pulls_in_no_drake_vision_gym_or_plotting():
    code = (
        "import sys, sf_policy.adl; bad = [m for m in ('pydrake', 'dvrk_drake', 'diagrams', 'cv2', 'gymnasium', "
        "'matplotlib', 'tqdm') if m in sys.modules]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_adl_list_and_show(capsys):
    assert main(["adl", "--builtin-trials", "4", "list"]) == 0
    out = capsys.readouterr().out
    assert "36 activities, 144 trials" in out and "measuring-cup-scoop-pour" in out and "set2-fig" in out
    assert "over-object reach-into-box, reach-over-mug, reach-into-pot" in out  # the channel sets too
    assert main(["adl", "--builtin-trials", "2", "show", "reach-into-pot"]) == 0
    assert "channels: position, orientation, obstacle" in capsys.readouterr().out
    assert main(["adl", "--builtin-trials", "4", "--seed", "1", "show", "hammer", "--trials", "2"]) == 0
    out = capsys.readouterr().out
    assert "hammer: 4 trials" in out and "builtin(seed=1)/hammer/1" in out and "speed_peaks_per_s" in out
    assert main(["adl", "--builtin-trials", "2", "show", "juggling"]) == 2
    assert "juggling" in capsys.readouterr().out


def test_adl_show_on_dim_files(tmp_path, capsys):
    write_dim(builtin_dataset(seed=2, trials_per_activity=2, activities=["sweep"]), tmp_path)
    assert main(["adl", "--data", f"dim:{tmp_path}", "show", "sweep"]) == 0
    assert "sweep: 2 trials from dim:" in capsys.readouterr().out


def test_adl_plot_writes_an_image(tmp_path, capsys):
    out = tmp_path / "fig15.png"
    assert main(["adl", "--builtin-trials", "3", "plot", "ours", "hammer", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"
    assert str(out) in capsys.readouterr().out


def test_normalised_path_starts_at_origin_with_unit_radius():
    trial = builtin_dataset(seed=0, trials_per_activity=1, activities=["paint"]).trials("paint")[0]
    for frame in ("tool", "world"):
        xyz = normalised_path(trial, frame)
        np.testing.assert_allclose(xyz[0], 0.0)
        assert np.linalg.norm(xyz, axis=1).max() == pytest.approx(1.0)
    with pytest.raises(ValueError, match="frame"):
        normalised_path(trial, "camera")


def test_bench_adl_prints_figures_and_json(capsys):
    assert main(["bench", "adl", "--trials-per-activity", "2", "--copies", "1", "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    figures = json.loads(lines[-1])
    assert figures["trials"] == 66 and figures["augmented_trials"] == 132
    assert figures["psm_transitions"] > 0 and figures["load_and_augment_s"] > 0
    assert any("load + augment" in line for line in lines)


def test_the_dataset_options_go_before_or_after_the_action(capsys):
    assert main(["adl", "--builtin-trials", "2", "--seed", "1", "show", "hammer", "--trials", "1"]) == 0
    before = capsys.readouterr().out
    assert (
        main(["adl", "show", "hammer", "--adl", "builtin", "--builtin-trials", "2", "--seed", "1", "--trials", "1"])
        == 0
    )
    assert capsys.readouterr().out == before and "hammer: 2 trials from builtin(seed=1)" in before
    assert main(["adl", "--builtin-trials", "2", "list", "--seed", "1"]) == 0  # one before, one after
    assert "builtin(seed=1): 36 activities, 72 trials" in capsys.readouterr().out
