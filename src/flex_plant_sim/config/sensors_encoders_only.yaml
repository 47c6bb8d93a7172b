# Encoders only (motor and link, as sensors_motor_link_gauges.yaml without the gauges): the
# set the state estimator refuses. A steady load bends a link without moving any encoder,
# so the links' quasi-static deflection (which the fast controller subtracts) is not seen;
# their vibration shows in the encoders only through the model's coupling
# (flex_estimator.core.check_observability). Kept to show the refusal, and to run on the
# model alone with allow_unobservable.
sensors:
  seed: 1
  sample_rate: 1000.0        # Hz
  motor_encoders:
    counts: 4096
    gear: [100.0, 50.0]
  link_encoders:
    counts: 4096
    gear: 1.0
