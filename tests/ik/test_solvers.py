"""Both solvers on the board cells, scored by forward kinematics (never joint vectors)."""

import numpy as np
import pytest

from ik.cell_table import UnreachableCellError, build_cell_table, clear_memory_cache
from ik.crosscheck import run_interleaved, summarize
from ik.mink_solver import MinkConfig, MinkSolver
from ik.mmc import MMCSolver
from minarm_mj.scene import BoardLayout

TIP_RADIUS = 0.004


def tip_on_cells(layout: BoardLayout) -> np.ndarray:
    return layout.cell_centres() + np.array([0.0, 0.0, TIP_RADIUS])


@pytest.fixture(scope="module")
def solvers(arm_model, kin):
    return {"mmc": MMCSolver(kin), "mink": MinkSolver(arm_model, kin)}


@pytest.mark.parametrize("layout", [BoardLayout(), BoardLayout(6, 6, 0.03)], ids=str)
@pytest.mark.parametrize("seed", ["home", "warm", "random"])
def test_both_solvers_reach_every_cell_pointer_down(kin, solvers, layout, seed):
    results = run_interleaved(solvers, tip_on_cells(layout), seed, np.random.default_rng(0))
    for name, res in results.items():
        stats = summarize(kin, res, tol_mm=1.0, max_tilt_deg=5.0)
        assert stats["success_rate"] == 1.0, (name, stats)
        assert stats["limit_violations"] == 0
        assert all(r.converged for r in res)


@pytest.mark.parametrize("name", ["mmc", "mink"])
def test_unreachable_target_reports_its_true_error(kin, solvers, name):
    target = np.array([0.6, 0.1, 0.006])
    result = solvers[name].solve(target)
    assert not result.converged
    true_error = np.linalg.norm(kin.fk(result.q) - target) * 1e3
    assert result.error_mm == pytest.approx(true_error, rel=1e-12)
    assert result.error_mm > 100.0
    assert kin.within_limits(result.q)


def test_mink_rejects_a_biasing_posture_cost(arm_model, kin):
    with pytest.raises(ValueError, match="posture cost"):
        MinkSolver(arm_model, kin, MinkConfig(posture_cost=1e-2))


def test_cell_table_hover_touch_and_disk_cache(kin, tmp_path):
    clear_memory_cache()
    layout = BoardLayout(3, 3, 0.03)
    solver = MMCSolver(kin)
    table = build_cell_table(
        solver, layout.cell_centres(), tip_radius=TIP_RADIUS, cache_dir=tmp_path
    )
    assert table.hover.shape == table.touch.shape == (9, 7)
    for q, target in [
        *zip(table.hover, table.hover_targets, strict=True),
        *zip(table.touch, table.touch_targets, strict=True),
    ]:
        assert np.linalg.norm(kin.fk(q) - target) < 1e-3
        assert kin.within_limits(q) and kin.tilt_deg(q) < 5.0
    np.testing.assert_allclose(table.hover_targets[:, 2] - table.touch_targets[:, 2], 0.021)
    files = list(tmp_path.glob("cell_table_*.npz"))
    assert len(files) == 1
    clear_memory_cache()
    again = build_cell_table(
        solver, layout.cell_centres(), tip_radius=TIP_RADIUS, cache_dir=tmp_path
    )
    np.testing.assert_array_equal(again.touch, table.touch)
    other = build_cell_table(
        solver, BoardLayout(3, 3, 0.031).cell_centres(), tip_radius=TIP_RADIUS, cache_dir=tmp_path
    )
    assert other.key != table.key and len(list(tmp_path.glob("cell_table_*.npz"))) == 2
    files[0].write_bytes(b"damaged")  # a damaged cache file is rebuilt, not trusted
    clear_memory_cache()
    rebuilt = build_cell_table(
        solver, layout.cell_centres(), tip_radius=TIP_RADIUS, cache_dir=tmp_path
    )
    np.testing.assert_allclose(rebuilt.touch, table.touch)


def test_cell_table_names_the_unreachable_cell(kin):
    centres = BoardLayout(1, 3, 0.2).cell_centres()  # cells at y = +0.2, 0, -0.2
    centres[:, 0] = [0.22, 0.22, 0.5]
    with pytest.raises(UnreachableCellError, match="cell 2 is unreachable"):
        build_cell_table(MMCSolver(kin), centres, tip_radius=TIP_RADIUS)


def test_truncated_or_misshapen_cache_file_is_rebuilt(kin, tmp_path):
    clear_memory_cache()
    centres = BoardLayout().cell_centres()
    solver = MMCSolver(kin)
    table = build_cell_table(solver, centres, tip_radius=TIP_RADIUS, cache_dir=tmp_path)
    (path,) = tmp_path.glob("cell_table_*.npz")
    whole = path.read_bytes()
    path.write_bytes(whole[: len(whole) // 2])  # a zip cut short: BadZipFile
    clear_memory_cache()
    rebuilt = build_cell_table(solver, centres, tip_radius=TIP_RADIUS, cache_dir=tmp_path)
    np.testing.assert_array_equal(rebuilt.touch, table.touch)
    bad = {name: np.zeros((2, 7)) for name in ("hover", "touch", "hover_targets", "touch_targets")}
    np.savez(path, **bad, error_mm=np.zeros((2, 2)), key=np.array(table.key))  # right key
    clear_memory_cache()
    rebuilt = build_cell_table(solver, centres, tip_radius=TIP_RADIUS, cache_dir=tmp_path)
    assert rebuilt.hover.shape == (8, 7)
    np.testing.assert_array_equal(rebuilt.touch, table.touch)
