"""`minarm report`: PNG figures that decode, and an HTML page with them embedded and the table."""

import base64
import io
import json
import re
from pathlib import Path

import pytest
from matplotlib.image import imread

from minarm_mj.cli import main
from minarm_mj.experiments.report import _by_board_figure, discover

BOARDS = (["--board", "BW/WB/BW/WB", "--start", "3,0"], ["--board", "BWWB/WBBW", "--start", "0,1"])


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Train runs made in-process (two learners, two boards, two seeds) and a failed one."""
    root = tmp_path_factory.mktemp("runs")
    for agent in ("factored", "q_learning"):
        for b, board in enumerate(BOARDS):
            for seed in range(2):
                argv = ["train", "--backend", "logic", "--agent", agent, *board, "--no-plots"]
                argv += ["--actions", "150", "--seed", str(seed)]
                assert main([*argv, "--out", str(root / f"{agent}-{b}-{seed}")]) == 0
    failed = root / "broken" / "seed-0"
    failed.mkdir(parents=True)
    error = {"error": "unknown agent '<b>nope</b>'", "argv": []}  # text to escape
    (failed / "error.json").write_text(json.dumps(error))
    return root


def test_report_figures_and_html(runs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    capsys.readouterr()
    out = runs / "report"
    assert main(["report", str(runs), "--out", str(out), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["runs"] == 8 and result["failed"] == 1
    names = {Path(p).name for p in result["figures"]}
    assert {"real_actions_to_optimum.png", "compute_per_action.png"} <= names
    assert len([n for n in names if n.startswith("curves_")]) == 2  # one per board
    for path in result["figures"]:
        image = imread(path)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    text = Path(result["html"]).read_text()
    embedded = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    assert len(embedded) == len(result["figures"])
    assert sorted(base64.b64decode(e) for e in embedded) == sorted(
        Path(p).read_bytes() for p in result["figures"]
    )
    assert imread(io.BytesIO(base64.b64decode(embedded[0]))).ndim == 3
    assert not re.search(r'(src|href)="(?!data:)', text)  # nothing outside the page
    assert "<table>" in text and "real actions to optimum" in text
    assert "q_learning" in text and "factored" in text and "<b>" not in text
    assert "unknown agent &#x27;&lt;b&gt;nope&lt;/b&gt;&#x27;" in text
    # the table says factored reached the optimum on 4x2 config A in every seed
    row = next(
        r for r in result["table"] if (r["learner"], r["board"]) == ("factored", "4x2, 4 black")
    )
    assert row["runs"] == 2 and row["reached"] == "2/2" and row["final_optimal"] == "1.00"


def test_report_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path)]) == 2
    assert "holds no finished run folder" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "absent")]) == 2


def test_a_learner_that_never_reached_the_optimum_is_drawn(runs: Path) -> None:
    """q_learning does not reach it in 150 real actions: shown at the cap, not left out."""
    found, _ = discover(runs)
    fig = _by_board_figure(found, "first_optimal", "real actions", "to optimum")
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["factored", "q_learning: median not reached (drawn at the cap)"]
    factored, q_learning = (c.lines[0].get_ydata() for c in ax.containers)
    assert list(q_learning) == [150, 150] and list(factored) == [12, 16]  # 2x4, then 4x2


def test_runs_of_different_k_are_not_pooled(tmp_path: Path) -> None:
    for k in (40, 80):
        argv = ["train", "--backend", "logic", "--agent", "factored", "--no-plots"]
        assert main([*argv, "--actions", str(k), "--out", str(tmp_path / f"k{k}")]) == 0
    found, _ = discover(tmp_path)
    assert sorted(r.learner for r in found) == ["factored K=40", "factored K=80"]
