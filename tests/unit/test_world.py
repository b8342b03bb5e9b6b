"""The emulated world's compiled tick and the force sensors' kernels against their plain
definitions: World.step is plant.step with World.torque at every sub-step, bit for bit; a
reading is clip(R^T F + bias + noise) with the noise stream of one draw per sample."""

from __future__ import annotations

import numpy as np

from handarm.kinematics import models
from handarm.kinematics.contact import Plane
from handarm.servo_emulator import plant
from handarm.servo_emulator.emulator_params import HeldObject, SensorParams
from handarm.servo_emulator.sensors import NOISE_BLOCK, ForceSensors
from handarm.servo_emulator.world import World


def touching_world() -> World:
    """The hand-arm at q0 pressing 2 mm into a plane through its first fingertip, holding
    the object: both kinds of contact act."""
    model = models.get("hand-arm")
    data = model.make_data()
    model.kinematics(model.q0, data)
    tip = data.tips[0, :3, 3]
    plane = Plane(point=(float(tip[0]) - 0.002, 0.0, 0.0), normal=(-1.0, 0.0, 0.0),
                  stiffness=1e4, damping=5.0)
    return World(model, plane, HeldObject())


def test_world_step_is_plant_step_with_the_contact_torque_at_every_substep() -> None:
    params = plant.hand_arm_params()
    q0 = models.get("hand-arm").q0
    hook_world, fused_world = touching_world(), touching_world()
    hooked, fused = plant.make_state(params, q0), plant.make_state(params, q0)
    rng = np.random.default_rng(3)
    touched = moved = 0.0
    for _ in range(300):
        tau = rng.normal(0.0, 0.3, params.n) + plant.gravity_torque(params, hooked.q)
        plant.step(params, hooked, tau, hook_world.torque, 1e-3, 10, out=hooked)
        fused_world.step(params, fused, tau, 1e-3, 10)
        assert np.array_equal(hooked.x, fused.x)
        touched = max(touched, float(np.abs(fused_world.contacts(fused.q, fused.qd).tau).max()))
    moved = float(np.abs(fused.q - q0).max())
    assert touched > 0.1 and moved > 1e-3  # the contacts pushed and the joints moved


def test_world_step_refuses_a_non_finite_torque_and_leaves_the_state() -> None:
    params = plant.hand_arm_params()
    world = touching_world()
    state = plant.make_state(params, models.get("hand-arm").q0)
    before = state.x.copy()
    tau = np.zeros(params.n)
    tau[4] = np.nan
    try:
        world.step(params, state, tau, 1e-3, 10)
    except ValueError as e:
        assert "finite" in str(e)
    else:
        raise AssertionError("a NaN torque was stepped")
    assert np.array_equal(state.x, before)


def test_sensor_noise_is_one_draw_per_sample_across_blocks() -> None:
    sigma, seed = 0.3, 11
    sensors = ForceSensors(SensorParams(noise_N=sigma, seed=seed), 1e-3)
    rng = np.random.default_rng(seed)
    zero, eye = np.zeros((3, 3)), np.tile(np.eye(3), (3, 1, 1))
    for _ in range(NOISE_BLOCK + 200):  # past a block boundary
        r = sensors.read(zero, np.zeros(3), eye, np.eye(3))
        np.testing.assert_array_equal(r.tips, rng.normal(0.0, sigma, size=(3, 3)))
        np.testing.assert_array_equal(r.palm, rng.normal(0.0, sigma, size=3))


def test_sensor_reading_rotates_biases_clips_and_flags() -> None:
    p = SensorParams(noise_N=0.0, bias_N=(0.5, -0.25, 0.0), saturation_N=20.0,
                     palm_saturation_N=50.0)
    sensors = ForceSensors(p, 1e-3)
    c, s = np.cos(0.4), np.sin(0.4)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    F = np.array([[1.0, 2.0, 3.0], [30.0, 0.0, 0.0], [np.nan, 0.0, 1.0]])
    Fp = np.array([0.0, -80.0, 2.0])
    r = sensors.read(F, Fp, np.stack([Rz, np.eye(3), np.eye(3)]), Rz)
    np.testing.assert_allclose(r.tips[0], Rz.T @ F[0] + p.bias_N, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(r.tips[1], [20.0, -0.25, 0.0])  # clipped at +20
    assert np.isnan(r.tips[2]).all()  # a NaN spreads through R^T F (0 * NaN), flags nothing
    palm = Rz.T @ Fp + p.bias_N
    np.testing.assert_allclose(r.palm, np.clip(palm, -50.0, 50.0), rtol=0, atol=1e-12)
    assert r.saturated.tolist() == [0, 1, 0, int(np.abs(palm).max() > 50.0)]
    assert r.saturated[3] == 1 and r.sample == 1
