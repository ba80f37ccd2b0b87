"""Kinematics of the UP + 2-UPS leg: IK against the json, FK(IK(p)) = p, feasibility."""

import json
from pathlib import Path

import numpy as np
import pytest

from hexsandbox.core.robot import (
    LEG_NAMES,
    body_to_leg,
    feasible,
    feasible_leg,
    fk,
    fk_leg,
    fk_leg_angles,
    ik,
    ik_leg,
    leg_points,
    leg_to_body,
    load_robot,
    thigh_jacobian,
)

SHARED_JSON = Path(__file__).resolve().parents[2] / "shared" / "robot" / "pp-hexapod.json"


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def random_feasible_feet(robot, n, rng):
    """Random feet (n, 6, 3) in BCS that are feasible for every leg."""
    out = []
    while sum(len(o) for o in out) < n:
        feet = robot.reference_feet + rng.uniform([-0.5, -0.35, -0.2], [0.5, 0.35, 0.25], (4 * n, 6, 3))
        out.append(feet[feasible(robot, feet).all(-1)])
    return np.concatenate(out)[:n]


def test_package_json_is_the_shared_one():
    packaged = json.loads(
        (Path(__file__).resolve().parents[1] / "hexsandbox/data/pp-hexapod.json").read_text()
    )
    if SHARED_JSON.exists():
        assert packaged == json.loads(SHARED_JSON.read_text())
    assert [leg["name"] for leg in packaged["legs"]] == list(LEG_NAMES)


def test_reference_stance_gives_listed_lengths(robot):
    lengths = ik(robot, robot.reference_feet)
    np.testing.assert_allclose(lengths, robot.reference_lengths, atol=1e-4)
    assert feasible(robot, robot.reference_feet).all()
    # The json says no universal-joint angle exceeds about 11 deg there.
    angles = ik_leg(robot, body_to_leg(robot, robot.reference_feet)).angles
    assert np.rad2deg(np.abs(angles)).max() < 11.5


def test_frames_round_trip(robot):
    p = np.random.default_rng(0).normal(size=(10, 6, 3))
    np.testing.assert_allclose(leg_to_body(robot, body_to_leg(robot, p)), p, atol=1e-14)


def test_fk_inverts_ik_on_random_feasible_feet(robot):
    rng = np.random.default_rng(1)
    feet = random_feasible_feet(robot, 500, rng)
    lengths = ik(robot, feet)
    guess = feet + rng.uniform(-0.05, 0.05, feet.shape)  # warm start near, not at, the answer
    np.testing.assert_allclose(fk(robot, lengths, guess), feet, atol=1e-9)


def test_fk_reports_convergence(robot):
    lengths = robot.reference_lengths.copy()
    p, ok = fk_leg(robot, lengths, body_to_leg(robot, robot.reference_feet))
    assert ok.all()
    np.testing.assert_allclose(ik_leg(robot, p).lengths, lengths, atol=1e-12)


def test_thigh_jacobian_against_differences(robot):
    """d(alpha1, beta1)/dl in closed form against central differences through FK, on a (K, M)
    batch; NaN where the IK is."""
    rng = np.random.default_rng(2)
    p = body_to_leg(robot, random_feasible_feet(robot, 40, rng)).reshape(5, 48, 3)
    sol = ik_leg(robot, p)
    jac = thigh_jacobian(sol)
    assert jac.shape == (5, 48, 2, 3)
    h = 1e-6
    diffs = [
        ik_leg(robot, fk_leg(robot, sol.lengths + h * e, p)[0]).thigh_angles
        - ik_leg(robot, fk_leg(robot, sol.lengths - h * e, p)[0]).thigh_angles
        for e in np.eye(3)
    ]
    np.testing.assert_allclose(jac, np.stack(diffs, -1) / (2 * h), atol=1e-7)
    unreachable = np.zeros((1, 3))
    assert np.isnan(thigh_jacobian(ik_leg(robot, unreachable))).all()


def test_fk_on_the_thigh_angles_agrees_with_fk(robot):
    """From a linear step off nearby angles: the same feet as fk_leg, and the IK of those feet."""
    rng = np.random.default_rng(3)
    p = body_to_leg(robot, random_feasible_feet(robot, 100, rng)).reshape(-1, 3)
    sol = ik_leg(robot, p)
    dl = rng.uniform(-0.03, 0.03, p.shape)
    guess = sol.thigh_angles + np.einsum("mij,mj->mi", thigh_jacobian(sol), dl)
    feet, ok, out = fk_leg_angles(robot, sol.lengths + dl, guess)
    ref, ok_ref = fk_leg(robot, sol.lengths + dl, p)
    assert ok.all() and ok_ref.all()
    np.testing.assert_allclose(feet, ref, atol=1e-10)
    again = ik_leg(robot, feet)
    for name in ("lengths", "thigh", "s2", "s3"):
        np.testing.assert_allclose(getattr(out, name), getattr(again, name), atol=1e-10)


def test_feasibility_limits(robot):
    feet = robot.reference_feet.copy()
    assert feasible(robot, feet).all()
    lowered = feet.copy()
    lowered[:, 2] = -0.75  # workspace fact: at 0.75 m some actuators drop below home length
    assert not feasible(robot, lowered).all()
    sol = ik_leg(robot, body_to_leg(robot, feet))
    assert feasible_leg(robot, sol).all()
    # Push one leg far out: the universal joint or the stroke must refuse it.
    far = feet.copy()
    far[0, :2] += [0.9, 0.9]
    assert not feasible(robot, far)[0]
    assert feasible(robot, far)[1:].all()


def test_workspace_facts(robot):
    # At hip height 0.9 m each reference foot can move 0.5 m forward and stay feasible.
    feet = robot.reference_feet.copy()
    feet[:, 2] = -0.9
    feet[:, 0] += 0.5
    assert feasible(robot, feet).all()


def test_leg_points_are_consistent(robot):
    pts = leg_points(robot, robot.reference_feet)
    lengths = ik(robot, robot.reference_feet)
    np.testing.assert_allclose(np.linalg.norm(pts["knee"] - pts["u1"], axis=-1), lengths[:, 0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts["s2"] - pts["u2"], axis=-1), lengths[:, 1], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(pts["s3"] - pts["u3"], axis=-1), lengths[:, 2], atol=1e-12)
    np.testing.assert_allclose(pts["u1"], robot.hips, atol=1e-12)
