"""Measured evidence of the simulated robot's nonlinearities: plots (PNG) and printed numbers.

    plant_evidence [--out DIR] [--config plant.yaml]
    plant_evidence --compare OVERRIDES.yaml [--config plant.yaml] [--doc tdcr_sim/doc/simulated_robot.md]

The first form writes the plots and prints the numbers. The second prints the calibration
figures (CALIBRATION) of the plant next to those of the same plant with the overrides of
OVERRIDES.yaml (e.g. config/plant_spatial_2ms.yaml, the slower exact-chord plant), and their ratio;
with --doc it writes the plant's effect sizes (EFFECTS) and that comparison into the doc.

Experiments (each also usable from tests with shorter settings):
- motor_step_response: motor velocity after a command step, with the tendon at pretension
  and under tension; the 63 % rise time is the lag time constant.
- hysteresis_loop: a slow triangular sweep of one tendon; tip position vs motor length
  draws a loop whose width comes from routing friction (compared with friction off).
- first_mode: ring-down of the first bending mode (frequency, damping ratio) per payload.
- payload_sag: the same bent pose (same motor lengths) with several tip payloads.
- pcc_gap: tip position of the plant vs the nominal constant-curvature prediction from the
  same motor lengths, over random poses, per payload.
"""

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from tdcr_core import pcc
from tdcr_core.constraint import apply_constraint
from tdcr_core.doc_markers import check_marked, write_marked
from tdcr_core.observation import DT, N_MOTORS, SECTIONS, TIP_POSITION
from tdcr_sim.plant import PlantConfig, TDCRPlant, read_overrides

PAYLOADS = (0.0, 0.05, 0.1)  # [kg] the tip payloads of the experiments


def section_pull(motor, rate):
    """Command that pulls one tendon at `rate` [m/s] and pays out its two section mates."""
    u = np.zeros(N_MOTORS)
    for other in SECTIONS[motor // 3]:
        u[other] = rate if other == motor else -rate / 2
    return u


def hold(plant, duration):
    """Step the plant with zero velocity for `duration` [s]."""
    for _ in range(int(round(duration / DT))):
        plant.step(np.zeros(N_MOTORS))


def drive_to(plant, target, duration, gain=3.0):
    """Move the motors to lengths `target` [m] (zero sum per section) with a motor-space P law."""
    for _ in range(int(round(duration / DT))):
        plant.step(apply_constraint(gain * (np.asarray(target) - plant.motor_lengths())))


def rise_time(times, values, start, final, fraction=0.632):
    """First time the response crosses start + fraction * (final - start) (linear interpolation)."""
    level = start + fraction * (final - start)
    progress = (np.asarray(values) - level) * np.sign(final - start)
    crossed = np.nonzero(progress >= 0)[0]
    if len(crossed) == 0 or crossed[0] == 0:
        return float("nan")
    i = crossed[0]
    t0, t1, v0, v1 = times[i - 1], times[i], progress[i - 1], progress[i]
    return float(t0 + (t1 - t0) * (-v0) / (v1 - v0))


def motor_step_response(config, motor=6, rate=8e-3, preload=0.0, duration=0.4, seed=0):
    """Velocity step of one motor; preload [m] first pulls the tendon in to load it.

    Returns times [s], true motor velocity [m/s], the 63 % rise time [s] and the tendon's
    tension [N] when the step starts.
    """
    plant = TDCRPlant(config, seed=seed)
    plant.reset()
    if preload > 0:
        for _ in range(int(round(preload / rate / DT))):
            plant.step(section_pull(motor, rate))
        hold(plant, 1.0)
    tension = float(plant.tendon_tensions()[motor])
    start = plant.motor_velocities()[motor]
    times, velocity = [0.0], [start]
    for k in range(int(round(duration / DT))):
        plant.step(section_pull(motor, rate))
        times.append((k + 1) * DT)
        velocity.append(plant.motor_velocities()[motor])
    times, velocity = np.array(times), np.array(velocity)
    return times, velocity, rise_time(times, velocity, start, rate), tension


def hysteresis_loop(config, motor=0, amplitude=2e-3, speed=0.5e-3, offset=0.0, payload=0.0, seed=0):
    """Slow triangular sweep of one tendon around `offset` [m]: one full cycle after a run-in.

    Returns motor lengths l [m], tip displacement along the tendon's side [m] over the last
    cycle, the loop width [m] (tip gap between the branches at the centre length) and the
    enclosed area [m^2] (positive for a loop that lags the input, as friction makes it).
    """
    plant = TDCRPlant(config, seed=seed, payload=payload)
    plant.reset()
    angle = plant.layout.tendon_angle[motor]
    side = np.array([np.cos(angle), np.sin(angle), 0.0])
    if offset > 0:
        drive_to(plant, section_pull(motor, offset), 3.0)
        hold(plant, 1.0)
    centre = plant.motor_lengths()[motor]
    leg = int(round(amplitude / speed / DT))
    for _ in range(leg):
        plant.step(section_pull(motor, speed))
    lengths, tip = [], []
    for direction in (-1.0, 1.0):
        for _ in range(2 * leg):
            o = plant.step(section_pull(motor, direction * speed))
            lengths.append(plant.motor_lengths()[motor])
            tip.append(o[TIP_POSITION] @ side)
    lengths, tip = np.array(lengths), np.array(tip)
    down, up = slice(0, 2 * leg), slice(2 * leg, 4 * leg)
    at_centre = [np.interp(centre, *_increasing(lengths[branch], tip[branch])) for branch in (down, up)]
    closed_l, closed_x = np.append(lengths, lengths[0]), np.append(tip, tip[0])
    area = 0.5 * np.sum(closed_l[:-1] * closed_x[1:] - closed_l[1:] * closed_x[:-1])
    return lengths, tip, float(at_centre[0] - at_centre[1]), float(area)


def _increasing(x, y):
    order = np.argsort(x)
    return x[order], y[order]


def bent_pose(motor=0, pull=4e-3):
    """Motor lengths of the test pose: one tendon pulled in by `pull`, its mates paid out."""
    return section_pull(motor, pull)


def payload_sag(config, payloads=PAYLOADS, pose=None, seed=0):
    """Tip positions [m] at the same motor lengths with each payload; sag relative to the first."""
    pose = bent_pose() if pose is None else pose
    tips, lengths = [], []
    for payload in payloads:
        plant = TDCRPlant(config, seed=seed, payload=payload)
        plant.reset()
        drive_to(plant, pose, 3.0)
        hold(plant, 1.5)
        tips.append(plant.tip_pose()[0])
        lengths.append(plant.motor_lengths())
    tips = np.array(tips)
    return tips, np.linalg.norm(tips - tips[0], axis=1), np.array(lengths)


def first_mode(config, payload=0.0, motor=6, seed=0):
    """Ring-down after a short tendon pulse: frequency [Hz] and damping ratio of the first mode.

    Returns times [s], the tip displacement [m] toward the tendon after the pulse (mean of the
    tail removed), the frequency and the damping ratio (log decrement over two periods).
    """
    plant = TDCRPlant(config, seed=seed, payload=payload)
    plant.reset()
    angle = plant.layout.tendon_angle[motor]
    side = np.array([np.cos(angle), np.sin(angle), 0.0])
    for direction in (1.0, -1.0):
        for _ in range(10):
            plant.step(section_pull(motor, direction * 12e-3))
    tip = np.array([plant.step(np.zeros(N_MOTORS))[TIP_POSITION] @ side for _ in range(250)])
    tip = tip - tip[-50:].mean()
    peaks = np.nonzero((tip[1:-1] > tip[:-2]) & (tip[1:-1] >= tip[2:]) & (tip[1:-1] > 0))[0] + 1
    if len(peaks) < 3:
        raise RuntimeError("no ring-down to measure (too much damping or friction)")
    frequency = 1.0 / (np.mean(np.diff(peaks[:4])) * DT)
    decrement = np.log(tip[peaks[0]] / tip[peaks[2]]) / 2
    return np.arange(len(tip)) * DT, tip, float(frequency), float(decrement / np.hypot(2 * np.pi, decrement))


def random_poses(n, max_bend=0.25, seed=0):
    """Motor lengths of n random PCC configurations with every section bent up to max_bend [rad]."""
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0, 2 * np.pi, (n, 3))
    bend = max_bend * np.sqrt(rng.uniform(0, 1, (n, 3)))
    q = np.stack([bend * np.cos(angle), bend * np.sin(angle)], -1).reshape(n, 6)
    return pcc.lengths_from_configuration(q)


def pcc_gap(config, payloads=PAYLOADS, poses=None, seed=0):
    """Distance [m] between plant tip and PCC prediction (nominal geometry, same motor lengths).

    Returns an array (len(payloads), n_poses) of gaps and one of tip displacements from the
    straight pose (for relative errors).
    """
    poses = random_poses(8, seed=seed) if poses is None else poses
    gaps, reach = [], []
    for payload in payloads:
        plant = TDCRPlant(config, seed=seed, payload=payload)
        straight = plant.reset()[TIP_POSITION]
        row_gap, row_reach = [], []
        for target in poses:
            drive_to(plant, target, 3.0)
            hold(plant, 1.0)
            tip = plant.tip_pose()[0]
            predicted, _ = pcc.forward_kinematics(plant.motor_lengths())
            row_gap.append(np.linalg.norm(tip - predicted))
            row_reach.append(np.linalg.norm(tip - straight))
        gaps.append(row_gap)
        reach.append(row_reach)
    return np.array(gaps), np.array(reach)


# (name, unit) of each figure calibration() returns, in its order.
CALIBRATION = (
    ("motor rise time, pretension", "ms"), ("motor rise time, tendon at 12 mm", "ms"),
    ("hysteresis width, straight", "mm"), ("hysteresis width, bent 5 mm", "mm"),
    ("hysteresis width, friction off", "mm"),
    *((f"first mode at {p * 1e3:.0f} g", "Hz") for p in PAYLOADS),
    *((f"first mode damping at {p * 1e3:.0f} g", "%") for p in PAYLOADS),
    *((f"sag at {p * 1e3:.0f} g", "mm") for p in PAYLOADS[1:]),
    *((f"PCC gap mean at {p * 1e3:.0f} g", "mm") for p in PAYLOADS),
    *((f"PCC gap max at {p * 1e3:.0f} g", "mm") for p in PAYLOADS),
)


def calibration(config):
    """The figures of CALIBRATION for a PlantConfig, in its units, from the experiments above."""
    no_friction = config.replace({"friction": {"base": 0.0, "capstan_coefficient": 0.0}})
    figures = [1e3 * motor_step_response(config, preload=preload)[2] for preload in (0.0, 12e-3)]
    figures += [1e3 * hysteresis_loop(cfg, offset=offset)[2]
                for cfg, offset in ((config, 0.0), (config, 5e-3), (no_friction, 0.0))]
    modes = [first_mode(no_friction, payload)[2:] for payload in PAYLOADS]
    figures += [frequency for frequency, _ in modes] + [100 * damping for _, damping in modes]
    figures += list(1e3 * payload_sag(config, PAYLOADS)[1][1:])
    gaps = pcc_gap(config, PAYLOADS)[0]
    figures += list(1e3 * gaps.mean(axis=1)) + list(1e3 * gaps.max(axis=1))
    return dict(zip((name for name, _ in CALIBRATION), figures))


_UNITS = dict(CALIBRATION)
# The effect sizes of tdcr_sim/doc/simulated_robot.md: (effect, how it is measured, its CALIBRATION figures).
EFFECTS = (
    ("motor lag", "63 % rise time of motor velocity after an 8 mm/s step, tendon at pretension",
     ("motor rise time, pretension",)),
    ("lag under tension", "the same after pulling the tendon in by 12 mm", ("motor rise time, tendon at 12 mm",)),
    ("hysteresis", "tip-position gap between the branches at the centre of a +-2 mm, 0.5 mm/s sweep of tendon 0, "
     "straight", ("hysteresis width, straight",)),
    ("hysteresis grows with bending", "the same sweep around a pose bent by 5 mm of tendon 0",
     ("hysteresis width, bent 5 mm",)),
    ("hysteresis is friction, not dynamics", "the straight sweep with routing friction off",
     ("hysteresis width, friction off",)),
    ("first bending mode (friction off)", "ring-down at 0 / 50 / 100 g: frequency",
     tuple(f"first mode at {p * 1e3:.0f} g" for p in PAYLOADS)),
    ("its damping", "the same ring-downs: damping ratio",
     tuple(f"first mode damping at {p * 1e3:.0f} g" for p in PAYLOADS)),
    ("sag", "tip displacement at the same motor lengths (tendon 0 pulled 4 mm), 50 / 100 g vs 0 g",
     tuple(f"sag at {p * 1e3:.0f} g" for p in PAYLOADS[1:])),
    ("PCC model gap", "distance between the simulated tip and the nominal PCC prediction from the measured motor "
     "lengths, 8 random poses, mean at 0 / 50 / 100 g", tuple(f"PCC gap mean at {p * 1e3:.0f} g" for p in PAYLOADS)),
    ("", "the same, largest", tuple(f"PCC gap max at {p * 1e3:.0f} g" for p in PAYLOADS)),
)


def effects_table(plant):
    """Markdown of EFFECTS with the values of `plant` (calibration figures)."""
    lines = ["| effect | measurement | value |", "|---|---|---|"]
    for effect, measurement, names in EFFECTS:
        values = " / ".join(f"{plant[name]:.3g}" for name in names)
        lines.append(f"| {effect} | {measurement} | {values} {_UNITS[names[0]]} |")
    return "\n".join(lines)


def compare_table(plant, variant, variant_name):
    """Markdown of the calibration figures of two plants side by side, with their ratio."""
    lines = [f"| figure | unit | plant | {variant_name} | plant / {variant_name} |", "|---|---|---|---|---|"]
    lines += [f"| {name} | {unit} | {plant[name]:.2f} | {variant[name]:.2f} | {plant[name] / variant[name]:.3f} |"
              for name, unit in CALIBRATION]
    return "\n".join(lines)


def compare(config, overrides, variant_name="variant", doc=None):
    """Print the calibration figures of `config` and of `config.replace(overrides)` side by side;
    with `doc`, also write the effects table and the comparison between its plant markers."""
    with ProcessPoolExecutor(2) as pool:  # the two plants in parallel, one per core
        plant, variant = pool.map(calibration, (config, config.replace(overrides)))
    print(f"{'figure':36s} {'unit':>4s} {'plant':>8s} {'variant':>8s} {'plant/variant':>13s}")
    for name, unit in CALIBRATION:
        print(f"{name:36s} {unit:>4s} {plant[name]:8.2f} {variant[name]:8.2f} {plant[name] / variant[name]:13.3f}")
    if doc is not None:
        write_marked(doc, "plant:effects", effects_table(plant))
        write_marked(doc, "plant:compare", compare_table(plant, variant, variant_name))


def main(argv=None):
    """Write the plant evidence plots to --out, or with --compare print the calibration table against a variant."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("plant_evidence"), help="folder for the PNG plots")
    parser.add_argument("--config", type=Path, default=None, help="plant YAML (default: the package's)")
    parser.add_argument("--dpi", type=int, default=100)
    parser.add_argument("--compare", type=Path, default=None, metavar="OVERRIDES",
                        help="print the calibration table against the plant with these overrides (no plots)")
    parser.add_argument("--doc", type=Path, default=None,
                        help="with --compare: write the effects table and the comparison between the file's "
                             "<!-- plant:effects --> and <!-- plant:compare --> markers")
    args = parser.parse_args(argv)
    if args.compare is not None:
        try:
            config, overrides = PlantConfig.load(args.config), read_overrides(args.compare)
            config.replace(overrides)
            if args.doc is not None:
                check_marked(args.doc, ["plant:effects", "plant:compare"])
        except (OSError, ValueError) as error:
            sys.exit(f"plant_evidence: {error}")
        compare(config, overrides, f"`{args.compare.name}`", args.doc)
        return

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = PlantConfig.load(args.config)
    no_friction = config.replace({"friction": {"base": 0.0, "capstan_coefficient": 0.0}})
    args.out.mkdir(parents=True, exist_ok=True)
    mm = 1e3

    # Motor lag, with the tendon at pretension and with the tendon loaded.
    fig, ax = plt.subplots(figsize=(6, 3.5))
    rate = 8e-3
    print("motor step response (motor 6, command step 8 mm/s):")
    for preload, label in ((0.0, "pretension only"), (12e-3, "tendon pre-pulled 12 mm")):
        t, v, tau, tension = motor_step_response(config, rate=rate, preload=preload)
        print(f"  {label:24s} tension {tension:5.1f} N   63% rise time {tau * 1e3:5.1f} ms")
        ax.plot(t * 1e3, v * mm, marker=".", label=f"{label} ({tension:.0f} N): {tau * 1e3:.0f} ms")
    ax.axhline(0.632 * rate * mm, color="grey", lw=0.8, ls="--")
    ax.set(xlabel="time after the step [ms]", ylabel="motor velocity [mm/s]", title="Motor step response")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "motor_step.png", dpi=args.dpi)
    plt.close(fig)

    # Hysteresis: straight-centred sweep, the same around a bent pose, and friction off.
    fig, (ax, detrended) = plt.subplots(1, 2, figsize=(10, 4.2))
    print("hysteresis (tendon 0, +-2 mm triangular sweep at 0.5 mm/s):")
    cases = (("straight, friction on", config, 0.0), ("bent 5 mm, friction on", config, 5e-3),
             ("straight, friction off", no_friction, 0.0))
    for label, cfg, offset in cases:
        lengths, tip, width, area = hysteresis_loop(cfg, offset=offset)
        print(f"  {label:24s} loop width {width * mm:5.2f} mm of tip, area {area * mm * mm:6.2f} mm^2, "
              f"tip stroke {np.ptp(tip) * mm:5.1f} mm")
        ax.plot(lengths * mm, tip * mm, label=f"{label}: width {width * mm:.1f} mm")
        trend = np.polyval(np.polyfit(lengths, tip, 1), lengths)
        detrended.plot((lengths - lengths.mean()) * mm, (tip - trend) * mm, label=label)
    ax.set(xlabel="motor length l0 [mm]", ylabel="tip displacement toward tendon 0 [mm]",
           title="Tip vs motor length, slow sweep")
    ax.legend(fontsize=8)
    detrended.set(xlabel="l0 - centre [mm]", ylabel="tip minus its linear trend [mm]",
                  title="The same loops, linear trend removed")
    fig.tight_layout()
    fig.savefig(args.out / "hysteresis.png", dpi=args.dpi)
    plt.close(fig)

    # First bending mode (friction off: the linear mode that feedback can destabilise).
    fig, ax = plt.subplots(figsize=(6, 3.5))
    print("first bending mode, ring-down after a tendon pulse (routing friction off):")
    for payload in PAYLOADS:
        t, tip, frequency, damping = first_mode(no_friction, payload)
        print(f"  {payload * 1e3:5.0f} g  {frequency:4.2f} Hz  damping ratio {100 * damping:4.1f} %")
        ax.plot(t, tip * mm, label=f"{payload * 1e3:.0f} g: {frequency:.2f} Hz, {100 * damping:.1f} %")
    ax.set(xlabel="time after the pulse [s]", ylabel="tip displacement [mm]", title="First bending mode")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "first_mode.png", dpi=args.dpi)
    plt.close(fig)

    # Sag under payload at one bent pose.
    payloads = PAYLOADS
    tips, sag, _ = payload_sag(config, payloads)
    print("sag at the bent pose (tendon 0 pulled 4 mm), relative to 0 g:")
    for payload, tip, s in zip(payloads, tips, sag):
        x, y, z = tip * mm
        print(f"  {payload * 1e3:5.0f} g  tip ({x:5.1f}, {y:4.1f}, {z:5.1f}) mm   sag {s * mm:5.1f} mm")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.bar([f"{p * 1e3:.0f} g" for p in payloads], sag * mm)
    ax.set(ylabel="tip displacement vs 0 g [mm]", title="Sag at the same motor lengths")
    fig.tight_layout()
    fig.savefig(args.out / "sag.png", dpi=args.dpi)
    plt.close(fig)

    # PCC model error.
    gaps, reach = pcc_gap(config, payloads)
    print("PCC prediction (nominal geometry, measured motor lengths) vs simulated tip, 8 poses:")
    for payload, gap, r in zip(payloads, gaps, reach):
        print(f"  {payload * 1e3:5.0f} g  gap mean {gap.mean() * mm:5.1f} mm  max {gap.max() * mm:5.1f} mm  "
              f"({100 * np.mean(gap / r):4.1f} % of the tip's excursion {r.mean() * mm:5.1f} mm)")
    fig, ax = plt.subplots(figsize=(5, 3.5))
    labels = [f"{p * 1e3:.0f} g" for p in payloads]
    ax.bar(labels, gaps.mean(axis=1) * mm, label="mean")
    ax.scatter(np.repeat(labels, gaps.shape[1]), gaps.ravel() * mm, color="k", s=8, label="poses")
    ax.set(ylabel="|p_sim - p_PCC| [mm]", title="Gap to the constant-curvature model")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "pcc_gap.png", dpi=args.dpi)
    plt.close(fig)
    print(f"plots written to {args.out}")


if __name__ == "__main__":
    main()
