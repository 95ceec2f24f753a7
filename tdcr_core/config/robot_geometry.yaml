# Nominal geometry of the TDCR (SI units), one definition for the PCC model (tdcr_core.pcc: the
# Jacobian baselines, trajectories, visualization) and the simulated robot (tdcr_sim's plant
# takes it as the geometry a plant config does not set itself). A real robot with other numbers
# gives the Jacobian controller its own file with this section (parameter geometry_file).
geometry:
  section_lengths: [0.256, 0.256, 0.256]  # [m] proximal first; 0.768 m in total (paper)
  routing_radius: 0.018         # [m] tendon holes on the spacer disks (moment arm)
  # [deg] angle of tendon i of section k (motor 3k + i) about z from +x: 120 deg apart within
  # a section, each section turned by 40 deg so the 9 holes never coincide.
  tendon_angles_deg: [[0.0, 120.0, 240.0], [40.0, 160.0, 280.0], [80.0, 200.0, 320.0]]
