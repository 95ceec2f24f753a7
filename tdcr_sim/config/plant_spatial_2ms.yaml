# Overrides of plant.yaml that give the slower, exact-chord plant the default was checked
# against: MuJoCo spatial tendons through sites at every disk hole (18 tendons, 315 sites),
# a 2 ms step with semi-implicit Euler and the Newton solver. Side by side with the default:
#   plant_evidence --compare tdcr_sim/config/plant_spatial_2ms.yaml   (calibration figures)
#   python benchmarks/plant_realtime.py                                   (real-time factors)
simulation:
  timestep: 0.002
  integrator: Euler
  tendon_model: spatial
  solver: Newton
friction:
  solreffriction: [0.004, 1.0]
  solimpfriction: [0.99, 0.999, 0.001]
