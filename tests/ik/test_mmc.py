import numpy as np
import pytest

from ik.mmc import MMCConfig, MMCSolver, SRSChain, mean_matrix

TARGET = np.array([0.25, 0.03, 0.006])


@pytest.fixture(scope="module")
def chain(kin):
    return SRSChain(kin)


def test_lengths_come_from_the_model(chain):
    np.testing.assert_allclose(chain.lengths, [0.18, 0.16, 0.10], atol=1e-12)


def test_read_back_round_trip(kin, chain):
    rng = np.random.default_rng(3)
    for _ in range(200):
        q = kin.random_q(rng)
        seed = kin.random_q(rng)
        q_back, clipped = chain.read_back(chain.segments(q), seed)
        assert kin.within_limits(q_back)
        assert q_back[6] == seed[6]  # the pointer roll is free: the seed's value stays
        if not clipped:
            np.testing.assert_allclose(chain.segments(q_back), chain.segments(q), atol=1e-12)


@pytest.mark.parametrize(
    "zeroed",
    [[3], [5], [1], [1, 3, 5]],
    ids=["straight elbow", "straight wrist", "vertical upper arm", "all straight"],
)
def test_read_back_degenerate_poses_keep_the_seed_roll(kin, chain, zeroed):
    q = np.array([0.4, 0.7, -0.5, 1.1, 0.3, 0.6, 0.2])
    q[zeroed] = 0.0
    seed = q + 0.05
    q_back, clipped = chain.read_back(chain.segments(q), seed)
    assert not clipped
    np.testing.assert_allclose(chain.segments(q_back), chain.segments(q), atol=1e-12)
    for pitch in zeroed:
        assert q_back[pitch - 1] == seed[pitch - 1]  # undefined roll: previous value kept


def test_negative_damping_is_rejected(kin):
    with pytest.raises(ValueError, match="damping"):
        mean_matrix(-0.1)
    with pytest.raises(ValueError, match="damping"):
        MMCSolver(kin, MMCConfig(damping=-1.0))


@pytest.mark.parametrize("mode", ["hard", "soft", "free"])
def test_every_iteration_keeps_lengths_and_clamps(kin, mode):
    solver = MMCSolver(kin, MMCConfig(pointer=mode))
    r = TARGET - solver.chain.shoulder
    states = []
    _, iterations, done = solver._relax(TARGET, kin.home, observe=lambda x: states.append(x.copy()))
    assert done and len(states) == iterations
    cone = np.cos(np.radians(solver.config.cone_deg))
    for x in states:
        np.testing.assert_allclose(np.linalg.norm(x[:3], axis=1), solver.chain.lengths, atol=1e-12)
        np.testing.assert_array_equal(x[5], r)
        if mode == "hard":
            np.testing.assert_allclose(x[2], [0.0, 0.0, -0.1], atol=1e-15)
        elif mode == "soft":
            assert -x[2, 2] / 0.1 >= cone - 1e-12


def test_a_solution_is_a_fixed_point(kin):
    solver = MMCSolver(kin)
    first = solver.solve(TARGET)
    again = solver.solve(kin.fk(first.q), seed=first.q)
    assert again.converged and again.iterations == 1
    np.testing.assert_allclose(again.q, first.q, atol=1e-12)


def test_consistent_chain_is_a_fixed_point_of_the_mean(chain, kin):
    segs = chain.segments(kin.home)
    x = np.vstack([segs, segs[0] + segs[1], segs[1] + segs[2], segs.sum(axis=0)])
    for d in (0.0, 0.5, 8.0):
        np.testing.assert_allclose(mean_matrix(d) @ x, x, atol=1e-15)


def test_soft_pointer_cone_is_respected(kin):
    result = MMCSolver(kin, MMCConfig(pointer="soft", cone_deg=3.0)).solve(TARGET)
    assert result.converged and result.tilt_deg <= 3.0 + 1e-6


def test_joint_limits_hold_from_random_seeds(kin):
    solver = MMCSolver(kin)
    rng = np.random.default_rng(5)
    for _ in range(30):
        result = solver.solve(TARGET + rng.uniform(-0.04, 0.04, 3) * [1, 1, 0], kin.random_q(rng))
        assert result.converged and kin.within_limits(result.q)
        assert result.error_mm <= 0.1 + 1e-9 and result.tilt_deg < 1e-3


def test_non_srs_model_is_refused():
    import mujoco

    from ik.kinematics import Kinematics

    xml = (
        """<mujoco><custom><numeric name="velocity_limit" data="1 1 1 1 1 1 1"/></custom>
    <worldbody><body><joint axis="1 0 0" range="-1 1"/><geom size=".01"/>"""
        + "".join(
            '<body pos="0 0 .1"><joint axis="0 1 0" range="-1 1"/><geom size=".01"/>'
            for _ in range(6)
        )
        + '<site name="tip" pos="0 0 .1"/>'
        + "</body>" * 7
        + """</worldbody>
    <keyframe><key name="home" qpos="0 0 0 0 0 0 0"/></keyframe></mujoco>"""
    )
    with pytest.raises(ValueError, match="S-R-S"):
        SRSChain(Kinematics.from_model(mujoco.MjModel.from_xml_string(xml)))
