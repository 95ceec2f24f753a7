# Overrides of plant.yaml that rebuild the earlier, slower plant: MuJoCo spatial tendons through
# sites at every disk hole (the exact chords), 18 tendons with 315 sites. The default fixed
# tendons were checked against it (calibration figures side by side):
#   plant_evidence --compare tdcr_driver/config/plant_spatial.yaml
#   python benchmarks/plant_realtime.py        (real-time factors of both)
simulation:
  tendon_model: spatial
