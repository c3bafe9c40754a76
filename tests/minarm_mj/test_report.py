"""`minarm report`: PNG figures that decode, and an HTML page with them embedded and the table."""

import base64
import io
import json
import re
from pathlib import Path

import pytest
from matplotlib.image import imread

from minarm_mj.cli import main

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
    (failed / "error.json").write_text(json.dumps({"error": "unknown agent 'nope'", "argv": []}))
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
    assert "q_learning" in text and "factored" in text and "unknown agent &#x27;nope&#x27;" in text
    # the table says factored reached the optimum on 4x2 config A in every seed
    row = next(
        r for r in result["table"] if (r["learner"], r["board"]) == ("factored", "4x2, 4 black")
    )
    assert row["runs"] == 2 and row["reached"] == "2/2" and row["final_optimal"] == "1.00"


def test_report_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path)]) == 2
    assert "holds no finished run folder" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "absent")]) == 2
