# Sensors of a flexible-joint arm instrumented on both sides of each joint spring: encoders
# on the motors and on the links (4096 counts/rev) and a strain gauge at each link's base,
# read at 1 kHz: the target configuration of issue 22 ("motor + link encoders, 4096
# counts/rev, base strain gauges with noise at 1 % of the paper scenario's peak strain").
#
# From Quanser: encoders on the motors and on the links is the layout of its flexible-joint
# sibling (2DSFJ); the motor encoders and gears are those of the 2DSFL (4096 counts/rev
# before 100:1 and 50:1) - that the 2DSFJ's are the same is our assumption.
# Ours: link encoders of 4096 counts/rev directly on the link shaft (gear 1: 1.53 mrad per
# count, about the paper scenario's peak joint deflection of 1.6 mrad, so delta = alpha -
# theta is still mostly the model's), and the gauges exactly as in
# sensors_quanser_2dsfl.yaml (half-thickness from EI and rho for a steel strip, noise 1 %
# of the paper scenario's peak base strain: 1.2071e-4 and 5.410e-5, see that file).
sensors:
  seed: 1
  sample_rate: 1000.0        # Hz
  motor_encoders:            # rotor angle alpha, joint side [rad]
    counts: 4096
    gear: [100.0, 50.0]
  link_encoders:             # link (hub) angle theta [rad]
    counts: 4096
    gear: 1.0
  strain_gauges:
    half_thickness: 7.673e-4 # m
    noise_fraction: 0.01
    reference_strain: [1.2071e-4, 5.410e-5]
  tip_accelerometers:
    enabled: false
