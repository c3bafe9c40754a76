import json

import mujoco
import pytest

from minarm_mj.cli import main


def run_json(capsys, argv):
    code = main(argv)
    return code, json.loads(capsys.readouterr().out)


def test_model_info_json(capsys):
    code, doc = run_json(capsys, ["model", "--info", "--json", "--rows", "3", "--cols", "3"])
    assert code == 0
    assert (doc["rows"], doc["cols"], doc["pitch"]) == (3, 3, 0.04)
    assert len(doc["cell_centres"]) == 9 and doc["tip_site"] == "tip"
    assert [j["name"] for j in doc["joints"]][:2] == ["shoulder_yaw", "shoulder_pitch"]


def test_model_export(tmp_path, capsys):
    path = tmp_path / "scene.xml"
    assert main(["model", "--export", str(path)]) == 0
    assert mujoco.MjModel.from_xml_path(str(path)).nsensor == 8


@pytest.mark.parametrize("solver", ["mmc", "mink"])
def test_ik_all_cells(capsys, solver):
    code, doc = run_json(capsys, ["ik", "--solver", solver, "--json"])
    assert code == 0 and len(doc) == 8
    for item in doc:
        assert set(item) == {
            "target",
            "q",
            "converged",
            "iterations",
            "error_mm",
            "tilt_deg",
            "time_ms",
        }
        assert item["converged"] and item["error_mm"] < 1.0 and item["tilt_deg"] < 5.0


def test_ik_unreachable_target_exits_3(tmp_path, capsys):
    csv = tmp_path / "t.csv"
    csv.write_text("x,y,z\n0.22,0.0,0.03\n0.7,0.0,0.0\n")
    code, doc = run_json(capsys, ["ik", "--targets", str(csv), "--pointer-free", "--json"])
    assert code == 3
    assert [d["converged"] for d in doc] == [True, False]
    assert doc[1]["error_mm"] > 200


@pytest.mark.parametrize(
    "text",
    [
        "a,b,c\n1,2,3\n",
        "x,y,z\n1,2\n",
        "x,y,z\n1,2,zz\n",
        "x,y,z\n",
        "x,y,z\n1,nan,3\n",
        b"\xff\xfex,y,z\n",
    ],
)
def test_ik_malformed_targets_exit_2_in_one_line(tmp_path, capsys, text):
    csv = tmp_path / "t.csv"
    csv.write_bytes(text if isinstance(text, bytes) else text.encode())
    assert main(["ik", "--targets", str(csv), "--json"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("minarm ik: error:") and err.count("\n") == 1
    assert str(csv) in err


def test_bad_options_exit_2(tmp_path, capsys):
    assert main(["ik", "--rows", "0"]) == 2
    assert main(["model", "--info", "--origin", "1"]) == 2
    assert main(["ik", "--targets", "/nonexistent.csv"]) == 2
    assert main(["model", "--export", str(tmp_path)]) == 2
    assert "is a folder" in capsys.readouterr().err
    assert main(["run", "--size", "13x7", "--out", str(tmp_path / "r")]) == 2
    assert not (tmp_path / "r").exists()  # refused before training, not after
    with pytest.raises(SystemExit) as info:
        main(["ik", "--solver", "jacobian"])
    assert info.value.code == 2


def test_run_trains_on_the_arm_and_renders_the_greedy_video(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["run", "--out", str(run), "--agent", "factored", "--actions", "30", "--size", "320x240"]
    code, doc = run_json(capsys, [*args, "--json"])
    assert code == 0
    assert doc["train"]["run_dir"] == str(run) and doc["train"]["greedy_optimal"] is True
    assert doc["train"]["misses"] == doc["train"]["wrong_cells"] == 0
    assert doc["render"]["video"] == str(run / "greedy.mp4") and (run / "greedy.png").exists()
    assert doc["render"]["episodes"][0]["touched"] == [7, 4, 3, 0]
