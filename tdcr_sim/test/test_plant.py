"""Physical properties of the simulated TDCR (short simulated episodes)."""

import numpy as np
import pytest

from tdcr_core import pcc
from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import DT, LENGTHS, OBS_DIM, SECTIONS, TIP_POSITION, TIP_ROTVEC, VELOCITIES, quat_to_rotvec
from tdcr_core.resources import config_path
from tdcr_sim import evidence
from tdcr_sim.evidence import (
    bent_pose,
    drive_to,
    first_mode,
    hysteresis_loop,
    motor_step_response,
    payload_sag,
    section_pull,
)
from tdcr_sim.mjcf import build_mjcf, layout
from tdcr_sim.plant import PlantConfig, TDCRPlant, read_overrides

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def config():
    return PlantConfig.load()


@pytest.fixture(scope="module")
def no_friction(config):
    return config.replace({"friction": {"base": 0.0, "capstan_coefficient": 0.0}})


def run(plant, commands):
    return np.array([plant.step(u) for u in commands])


@pytest.mark.parametrize("tendon_model, wraps_per_disk, extra", [("spatial", 1, 1), ("fixed", 2, 0)])
def test_model_routes_distal_tendons_through_proximal_sections(config, tendon_model, wraps_per_disk, extra):
    import mujoco

    config = config.replace({"simulation": {"tendon_model": tendon_model}})
    model = mujoco.MjModel.from_xml_string(build_mjcf(config))
    lay = layout(config)
    assert lay.n_links == 24 and abs(sum(lay.link_lengths) - 0.768) < 1e-12
    assert model.njnt == 24 * 2 + 9 and model.nu == 9 and model.ntendon == 18
    for tendon, disks in ((0, 8), (3, 16), (6, 24)):
        route = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TENDON, f"route_{tendon}")
        # spatial: the base hole and one site per disk passed; fixed: both hinges of every disk passed
        assert model.tendon_num[route] == wraps_per_disk * disks + extra


def test_fixed_tendons_measure_the_spatial_routing(config):
    """The linear routing of the fixed tendons follows the exact chords of the spatial tendons to
    within 0.1 mm at section bends up to 1 rad (and the spools moved)."""
    import mujoco

    models = []
    for kind in ("fixed", "spatial"):
        model = mujoco.MjModel.from_xml_string(build_mjcf(config.replace({"simulation": {"tendon_model": kind}})))
        models.append((model, mujoco.MjData(model)))
    model = models[0][0]
    bend = np.array([[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"bend_{a}_{j}")]
                      for a in "xy"] for j in range(1, 25)])
    motors = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"motor_{t}")] for t in range(9)]

    def routing(q):
        lengths = []
        for model, data in models:
            data.qpos[:] = q
            mujoco.mj_fwdPosition(model, data)
            lengths.append(data.ten_length.copy())
        return lengths

    rest = routing(np.zeros(model.nq))
    rng = np.random.default_rng(0)
    for _ in range(10):
        q = np.zeros(model.nq)
        q[motors] = rng.uniform(-0.02, 0.02, 9)
        for section in range(3):
            angle, total = rng.uniform(0, 2 * np.pi), rng.uniform(0, 1.0)
            q[bend[8 * section:8 * section + 8]] = total / 8 * np.array([np.cos(angle), np.sin(angle)])
        fixed, spatial = routing(q)
        assert np.abs(spatial - rest[1]).max() > 5e-3  # centimetre-scale tendon travel
        np.testing.assert_allclose(fixed - rest[0], spatial - rest[1], atol=1e-4)


def test_reset_step_api(config):
    plant = TDCRPlant(config)
    o = plant.reset()
    assert o.shape == (OBS_DIM,) and plant.time == 0.0
    assert np.allclose(o[LENGTHS], 0.0, atol=1e-5)
    np.testing.assert_allclose(o[TIP_POSITION], [0, 0, 0.768], atol=1e-6)
    o = plant.step(section_pull(0, 5e-3))
    assert plant.time == pytest.approx(DT)
    times, positions, quats = plant.tip_samples()
    assert len(times) == config.substeps == positions.shape[0] == quats.shape[0]
    assert np.all(np.diff(times) > 0) and times[-1] == pytest.approx(plant.time)
    p, q = plant.tip_pose()
    np.testing.assert_allclose(positions[-1], p)
    np.testing.assert_allclose(o[TIP_POSITION], p)
    np.testing.assert_allclose(o[TIP_ROTVEC], quat_to_rotvec(q), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(quats, axis=1), 1.0)


@pytest.mark.parametrize("bad", [np.zeros(8), np.zeros(10), np.zeros((1, 9)),
                                 np.r_[np.nan, np.zeros(8)], np.r_[np.inf, np.zeros(8)]])
def test_bad_command_raises(config, bad):
    plant = TDCRPlant(config)
    plant.reset()
    with pytest.raises(ValueError):
        plant.step(bad)


def test_step_before_reset_raises(config):
    with pytest.raises(RuntimeError):
        TDCRPlant(config).step(np.zeros(9))


def test_bad_payload_raises(config):
    with pytest.raises(ValueError):
        TDCRPlant(config, payload=-0.1)


def test_constraint_is_applied_again(config):
    raw = [np.array([0.05, 0.0, 0.0, 0.01, 0.02, 0.0, -0.03, 0.0, 0.04])] * 30
    a, b = TDCRPlant(config, seed=3), TDCRPlant(config, seed=3)
    a.reset(), b.reset()
    np.testing.assert_allclose(run(a, raw), run(b, [apply_constraint(u) for u in raw]), rtol=1e-9, atol=1e-12)
    # Zero net extension: the drives' set points sum to zero in every section; the spools
    # themselves lag their set points a little under load.
    for section in SECTIONS:
        assert abs(a.data.act[list(section)].sum()) < 1e-12
        assert abs(a.motor_lengths()[list(section)].sum()) < 1e-3
    assert np.abs(a.motor_velocities()).max() <= apply_constraint(raw[0]).max() * 1.05


def test_deterministic_for_a_seed(config):
    commands = [section_pull(6, 8e-3)] * 20 + [section_pull(1, -6e-3)] * 20
    first, again, other = (TDCRPlant(config, seed=s) for s in (7, 7, 8))
    for plant in (first, again, other):
        plant.reset()
    o1, o2, o3 = run(first, commands), run(again, commands), run(other, commands)
    np.testing.assert_array_equal(o1, o2)
    assert not np.array_equal(o1[:, VELOCITIES], o3[:, VELOCITIES])  # encoder noise depends on the seed
    np.testing.assert_allclose(o1[:, TIP_POSITION], o3[:, TIP_POSITION])  # the physics does not


def test_motor_lag_time_constant_and_slower_under_tension(config):
    _, v, rise_free, tension_free = motor_step_response(config, rate=8e-3, duration=0.3)
    assert 0.035 < rise_free < 0.08  # about the configured 50 ms
    assert v[-1] == pytest.approx(8e-3, rel=0.1)
    _, _, rise_loaded, tension_loaded = motor_step_response(config, rate=8e-3, preload=12e-3, duration=0.3)
    assert tension_loaded > 3 * tension_free
    assert rise_loaded > 1.2 * rise_free


def test_transmission_compliance_motor_length_exceeds_tendon_shortening(config):
    plant = TDCRPlant(config)
    plant.reset()
    route = plant._route[0]
    rest = plant.data.ten_length[route]
    drive_to(plant, bent_pose(0, 6e-3), 3.0)
    shortening = rest - plant.data.ten_length[route]
    tension = plant.tendon_tensions()[0]
    assert tension > 10.0
    stretch = plant.motor_lengths()[0] - shortening
    # The cable stretched by roughly the added tension over its stiffness (plus a little creep).
    k = config["transmission"]["stiffness"]
    assert 0.8 * (tension - 3.0) / k < stretch < 1.6 * (tension - 3.0) / k


def test_hysteresis_loop_has_area_and_grows_with_bending(config, no_friction):
    _, tip, width_straight, area_straight = hysteresis_loop(config, speed=1e-3)
    _, _, width_bent, area_bent = hysteresis_loop(config, speed=1e-3, offset=5e-3)
    _, _, width_free, _ = hysteresis_loop(no_friction, speed=1e-3)
    assert np.ptp(tip) > 0.02  # +-2 mm of tendon moves the tip by centimetres
    assert area_straight > 0 and width_straight > 1e-3
    assert area_bent > 1.3 * area_straight and width_bent > 1.3 * width_straight
    assert abs(width_free) < 0.3 * width_straight  # the loop comes from friction, not dynamics


def test_first_bending_mode_lightly_damped_and_softened_by_payload(no_friction):
    _, _, f_free, zeta_free = first_mode(no_friction, 0.0)
    _, _, f_loaded, zeta_loaded = first_mode(no_friction, 0.1)
    assert 1.5 < f_free < 3.0 and 0.01 < zeta_free < 0.15
    assert f_loaded < 0.85 * f_free and zeta_loaded < 0.15


def test_sag_grows_with_payload(config):
    tips, sag, lengths = payload_sag(config, (0.0, 0.05, 0.1))
    assert sag[0] == 0.0 and 0 < sag[1] < sag[2] < 0.05
    assert sag[2] > 2e-3
    assert tips[0, 2] > tips[1, 2] > tips[2, 2]
    np.testing.assert_allclose(lengths[1:], lengths[:1].repeat(2, 0), atol=2e-4)


def test_tip_follows_tendon_like_the_pcc_model(config):
    plant = TDCRPlant(config)
    plant.reset()
    drive_to(plant, bent_pose(0, 2e-3) + bent_pose(7, 1e-3), 3.0)
    tip = plant.tip_pose()[0]
    predicted, _ = pcc.forward_kinematics(plant.motor_lengths())
    excursion = np.linalg.norm(predicted[:2])
    assert excursion > 0.02
    assert np.linalg.norm(tip - predicted) < 0.3 * excursion


def test_day_drift_changes_response_and_session_rezeroes(config):
    commands = [section_pull(0, 10e-3)] * 40
    nominal, drifted = TDCRPlant(config, day=0), TDCRPlant(config, day=3)
    o_nominal = (nominal.reset(), run(nominal, commands))
    o_drifted = (drifted.reset(), run(drifted, commands))
    for start, _ in (o_nominal, o_drifted):
        assert np.allclose(start[LENGTHS], 0.0, atol=1e-5)
    gap = np.linalg.norm(o_nominal[1][-1, TIP_POSITION] - o_drifted[1][-1, TIP_POSITION])
    assert gap > 1e-4
    # The same day again is the same robot; a new session starts from zeroed lengths at rest.
    again = TDCRPlant(config, day=3)
    again.reset()
    np.testing.assert_allclose(run(again, commands)[:, TIP_POSITION], o_drifted[1][:, TIP_POSITION])
    restart = drifted.reset()
    assert drifted.time == 0.0 and np.allclose(restart[LENGTHS], 0.0, atol=1e-5)
    np.testing.assert_allclose(restart[TIP_POSITION], o_drifted[0][TIP_POSITION], atol=1e-9)


def test_stable_with_a_stiffer_robot_and_saturating_commands(config):
    """The stiffest backbone modes sit near the explicit limit of the 2.5 ms step; the implicit
    joint damping keeps them stable with 30 % stiffer joints and tendons (beyond any drift day)."""
    stiff = config.replace({"backbone": {"joint_stiffness": 1.3 * config["backbone"]["joint_stiffness"]},
                            "transmission": {"stiffness": 1.3 * config["transmission"]["stiffness"]}})
    plant = TDCRPlant(stiff, payload=0.2)
    o = plant.reset()
    rng = np.random.default_rng(1)
    command = np.zeros(9)
    for _ in range(250):
        command = 0.97 * command + 0.03 * rng.normal(0, 0.04, 9)  # saturates the 12.6 mm/s limit
        o = plant.step(apply_constraint(command - 2.0 * o[LENGTHS]))
    assert np.all(np.isfinite(o)) and np.abs(plant.motor_velocities()).max() < 0.05


def test_unstable_physics_raises_instead_of_a_silent_reset(config):
    from tdcr_sim.plant import PlantDivergedError

    plant = TDCRPlant(config)
    plant.reset()
    plant.data.qvel[plant._motor_dof[0]] = 1e12  # MuJoCo resets a state like this one
    with pytest.raises(PlantDivergedError):
        plant.step(np.zeros(9))


def test_payload_at_rest_and_heavy_payload_stays_finite(config):
    plant = TDCRPlant(config, payload=0.2)
    o = plant.reset()
    commands = [section_pull(3, 12e-3)] * 50 + [np.zeros(9)] * 50
    obs = run(plant, commands)
    assert np.all(np.isfinite(obs))
    assert obs[-1, TIP_POSITION][2] < o[TIP_POSITION][2]


@pytest.fixture(scope="module")
def spatial_2ms(config):
    return config.replace(read_overrides(config_path("tdcr_sim", "plant_spatial_2ms.yaml")))


def test_default_plant_moves_like_the_spatial_2ms_plant(config, spatial_2ms):
    """The fast default (fixed tendons, 2.5 ms, PGS) against the exact-chord 2 ms plant: the same
    motion to a small fraction of the stroke over pulls, reversals (friction) and a rest."""
    assert spatial_2ms["simulation"]["tendon_model"] == "spatial" and config.substeps == 8
    assert spatial_2ms.substeps == 10
    commands = ([section_pull(0, 10e-3)] * 25 + [section_pull(0, -6e-3) + section_pull(7, 8e-3)] * 25
                + [np.zeros(9)] * 25)
    fast, exact = TDCRPlant(config, seed=2), TDCRPlant(spatial_2ms, seed=2)
    fast.reset(), exact.reset()
    o_fast, o_exact = run(fast, commands), run(exact, commands)
    stroke = np.ptp(o_exact[:, TIP_POSITION], axis=0).max()
    assert stroke > 0.02
    assert np.abs(o_fast[:, TIP_POSITION] - o_exact[:, TIP_POSITION]).max() < 0.02 * stroke
    np.testing.assert_allclose(o_fast[:, LENGTHS], o_exact[:, LENGTHS], atol=0.02 * np.abs(o_exact[:, LENGTHS]).max())
    times, _, _ = fast.tip_samples()
    np.testing.assert_allclose(np.diff(times), 0.0025)


def test_config_choices_are_checked(config):
    with pytest.raises(ValueError, match="tendon_model"):
        TDCRPlant(config.replace({"simulation": {"tendon_model": "wrapped"}}))
    # Euler integrates the motor loop's damping explicitly: too stiff for a 2.5 ms step.
    with pytest.raises(ValueError, match="motor loop damping"):
        config.replace({"simulation": {"integrator": "Euler"}})
    config.replace({"simulation": {"integrator": "Euler", "timestep": 0.002},
                    "friction": {"solreffriction": [0.004, 1.0]}})


@pytest.mark.parametrize("text, message", [("simulation: [1, 2]\n", "expected a mapping"),
                                           ("gears: {ratio: 3}\n", "unknown parameter group"),
                                           ("simulation: {timestep: [\n", "not valid YAML")])
def test_bad_overrides_file_is_one_clear_line(tmp_path, capsys, text, message):
    path = tmp_path / "variant.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        read_overrides(path)
    with pytest.raises(SystemExit) as exit_info:
        evidence.main(["--compare", str(path)])
    assert str(path) in str(exit_info.value) and message in str(exit_info.value)
    assert "\n" not in str(exit_info.value)



def test_the_doc_tables_name_every_figure_once(tmp_path):
    plant = {name: float(k + 1) for k, (name, _) in enumerate(evidence.CALIBRATION)}
    effects = evidence.effects_table(plant).splitlines()
    assert len(effects) == 2 + len(evidence.EFFECTS)
    assert effects[2].startswith("| motor lag | 63 % rise time") and effects[2].endswith(" | 1 ms |")
    shown = [name for _, _, names in evidence.EFFECTS for name in names]
    assert sorted(shown) == sorted(plant), "every calibration figure is in the effects table, once"
    halved = {name: value / 2 for name, value in plant.items()}
    compare = evidence.compare_table(plant, halved, "`exact.yaml`").splitlines()
    assert compare[0] == "| figure | unit | plant | `exact.yaml` | plant / `exact.yaml` |"
    assert compare[2] == "| motor rise time, pretension | ms | 1.00 | 0.50 | 2.000 |"
    assert len(compare) == 2 + len(evidence.CALIBRATION)
    doc = tmp_path / "doc.md"
    doc.write_text("<!-- plant:effects:begin -->\n<!-- plant:effects:end -->\n")
    overrides = tmp_path / "variant.yaml"
    overrides.write_text("simulation: {timestep: 0.002}\n")
    with pytest.raises(SystemExit, match="no <!-- plant:compare:begin -->"):
        evidence.main(["--compare", str(overrides), "--doc", str(doc)])  # refused before any experiment
