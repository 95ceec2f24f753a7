# Simulated tendon-driven continuum robot (MuJoCo plant). SI units throughout.
# Sign convention: motor length l > 0 means the tendon is pulled in (shortened on the robot
# side); l is zeroed at every reset (a new session), like the real robot's encoders.
# tdcr_base: origin at the base disk centre, z along the straight backbone (up), REP 103.

geometry:
  # section_lengths, routing_radius and tendon_angles_deg come from the robot's nominal geometry
  # (tdcr_core's config/robot_geometry.yaml) unless set here, so the PCC model and the simulation
  # share one set of numbers.
  links_per_section: 8          # [-] rigid links per section (24 in all) approximating the continuous backbone
  disk_radius: 0.025            # [m] spacer disk radius (inertia only; contacts are off)
  backbone_mass: 0.25           # [kg] disks + rod, lumped at each disk
  base_to_motor: 0.06           # [m] free tendon length between motor spool and the base hole

backbone:
  joint_stiffness: 6.0          # [N*m/rad] per hinge; EI ~ 0.19 N*m^2 (2.5 mm NiTi rod) over 32 mm
  joint_damping: 0.1            # [N*m*s/rad] light structural damping: first mode few % damped
  armature: 1.0e-5              # [kg*m^2] rotor-like inertia per hinge; keeps the stiff chain well conditioned
  joint_range_deg: 35.0         # [deg] per hinge; a mechanical stop far beyond normal use (prevents folding over)

transmission:
  stiffness: 1.0e+4             # [N/m] series elasticity of tendon + spool + coupling; l != effective length under load
  pretension: 3.0               # [N] tension of every tendon at the straight rest pose
  creep_compliance_ratio: 0.15  # [-] long-term extra compliance of the tendon (viscoelastic creep), relative to 1/stiffness
  creep_time_constant: 8.0      # [s] time constant of that creep (standard linear solid)

friction:
  base: 0.4                     # [N] Coulomb friction of each tendon along its routing at zero tension
  capstan_coefficient: 0.12     # [1/rad] mu in T*(1 - exp(-mu*wrap)): friction grows with tension and bending
  max: 8.0                      # [N] cap on the routing friction of one tendon
  # Pitfall: MuJoCo's default solreffriction (0.02 s) makes dry friction act like a slow
  # damper and hides hysteresis. A stiff friction constraint (time constant = 2 * timestep,
  # i.e. the smallest MuJoCo accepts) with impedance near 1 gives real stick-slip hysteresis.
  solreffriction: [0.005, 1.0]  # [s, -] time constant (2 * simulation.timestep) and damping ratio of the friction constraint
  # [-, -, m] impedance of the friction constraint. 0.992 (was 0.99 at a 2 ms step): the longer
  # step's slower time constant is offset by (1 - d) / d shrunk in proportion (2 / 2.5), so the
  # loops keep their widths (plant_evidence --compare config/plant_spatial_2ms.yaml).
  solimpfriction: [0.992, 0.999, 0.001]

motor:
  time_constant: 0.05           # [s] first-order lag of motor velocity to a velocity command, tendon at pretension
  tension_lag_gain: 1.5         # [-] lag grows as tau * (1 + gain * (T - pretension) / stall_force): response coupled with torque
  stall_force: 40.0             # [N] peak spool force; the tendon back-drives the motor beyond it
  holding_stiffness: 1.0e+5     # [N/m] position-loop stiffness of the drive; following error = tension / stiffness
  # [kg] rotor inertia reflected to the tendon (J * ratio^2 / r^2). With the Euler integrator it
  # also bounds the explicit loop damping per physics step (damping * timestep / mass <= 1).
  reflected_mass: 30.0

payload:
  mass: 0.0                     # [kg] default tip payload (TDCRPlant(payload=...) overrides)
  radius: 0.015                 # [m] payload sphere radius (for its inertia)
  offset: 0.015                 # [m] payload centre above the tip disk

simulation:
  # [s] physics step; 8 substeps per 50 Hz control step. 2.5 ms (was 2 ms) gives the same
  # calibration figures within 1.5 % (plant_evidence --compare config/plant_spatial_2ms.yaml)
  # at 80 % of the steps. The stiffest backbone modes are near the explicit limit at 2.5 ms; the
  # implicit joint damping keeps them stable, also with 30 % stiffer joints and tendons
  # (test_plant.py). At 4 ms the stiff friction constraint chatters (a sub-millimetre
  # stick-slip ripple that is a numerical artefact).
  timestep: 0.0025
  # implicitfast (was Euler): the motor loop's damping is integrated implicitly, which the
  # 2.5 ms step needs (Euler: damping * timestep / reflected_mass must stay <= 1).
  integrator: implicitfast
  # fixed (was spatial): tendon lengths linear in the joint angles, equal to the chords through
  # the disk holes within 0.1 mm at up to 1 rad of bending per section. Under MuJoCo 4.2 the
  # spatial tendons' 315 sites cost about as much (benchmarks/plant_realtime.py); fixed stays
  # because the shipped models learnt from this plant. spatial: config/plant_spatial_2ms.yaml.
  tendon_model: fixed
  # PGS (was Newton): the 9 friction rows are solved in constraint space instead of
  # factorising the 57-dof Hessian: the same solution, cheaper.
  solver: PGS
  settle_time: 1.5              # [s] simulated at zero command before each session's zeroing
  gravity: [0.0, 0.0, -9.81]    # [m/s^2] robot stands upright, gravity along -z

encoder:
  length_noise_std: 2.0e-6      # [m] encoder noise on l (about one microstep)
  velocity_noise_std: 5.0e-5    # [m/s] noise of the drive's velocity estimate
  length_resolution: 1.0e-6     # [m] encoder quantisation of l

mocap:
  rate: 120.0                   # [Hz] camera frame rate (paper)
  position_noise_std: 2.0e-4    # [m] per-axis marker-body position noise (0.2 mm)
  rotation_noise_std_deg: 0.2   # [deg] per-axis rotation noise of the rigid body
  latency: 0.004                # [s] mean delay from exposure to the pose stamp's arrival
  latency_jitter: 0.001         # [s] std of that delay (samples stay in order)
  dropout_probability: 0.01     # [-] chance a single frame is missing (marker occlusion)
  gap_probability: 0.0003       # [-] chance per frame that a short tracking gap starts (one every ~30 s)
  gap_duration: [0.03, 0.15]    # [s] uniform range of a gap's length
  # Static transform that maps tdcr_base into the mocap world frame: p_world = R p_base + t.
  world_from_base_translation: [0.0, 0.0, 0.0]   # [m]
  world_from_base_quaternion: [0.0, 0.0, 0.0, 1.0]  # [x, y, z, w]

drift:
  # Day-to-day variation: TDCRPlant(day=d) draws these relative/absolute perturbations from a
  # generator seeded by (seed, d); day 0 is the nominal robot.
  seed: 20240601                # [-] base seed of the drift draws
  joint_stiffness_rel: 0.04     # [-] std of the relative change of backbone stiffness (temperature, fatigue)
  friction_rel: 0.15            # [-] std of the relative change of routing friction (lubrication, wear)
  motor_time_constant_rel: 0.10 # [-] std of the relative change of motor lag
  transmission_stiffness_rel: 0.05  # [-] std of the relative change of tendon stiffness
  transmission_offset: 3.0e-4   # [m] std of each tendon's slack-length offset (re-tensioning, creep)
