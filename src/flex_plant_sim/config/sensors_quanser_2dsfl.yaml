# Sensors shaped like Quanser's 2-DOF Serial Flexible Link robot (2DSFL): motor encoders and
# one strain gauge at the base of each link, read at 1 kHz. Load with
# flex_plant_sim.sensors.load_sensors; channel names and laws in that module's docstring.
#
# From Quanser's 2DSFL product data: quadrature motor encoders of 4 x 1024 = 4096 counts per
# revolution before the gears, gears of 100:1 (joint 1) and 50:1 (joint 2), one strain gauge
# at each link's base, 1 kHz sampling (QUARC). The arm itself is our model (the paper's
# Table I), not Quanser's; the 2DSFL has rigid joints, ours are flexible (k_s), and it has
# no link-side encoder, so theta is seen only through the model here.
#
# Ours (not Quanser's):
# - half_thickness 7.673e-4 m: a rectangular steel strip with the paper's EI = 1 N m^2 and
#   rho = 0.2 kg/m (E = 200 GPa, 7850 kg/m^3): t = sqrt(12 EI rho_steel / (rho E))
#   = 1.5346 mm, width 16.6 mm (aluminium gives the same t within 0.2 %).
# - gauge noise: 1 % of the paper scenario's peak base strain, per link. The peak, from the
#   offline simulation of the paper scenario (SNHC, residual gains, the true state, 6 s,
#   flex_bringup.closed_loop.run_offline(build_stack('snhc', 'residual'), 6.0), strain
#   h * phi''(0) . q of every row): |eps1| 1.2071e-4 at t = 0.999 s, |eps2| 5.410e-5 at
#   t = 1.005 s.
# - gain 1 (the output is the strain itself), bias 0, no ADC quantisation on the gauges,
#   no noise on the encoders (quantisation only), seed 1.
sensors:
  seed: 1
  sample_rate: 1000.0        # Hz: the control period of 1 ms
  motor_encoders:            # rotor angle alpha, joint side [rad]
    counts: 4096             # counts/rev of the motor shaft (4 x 1024 quadrature)
    gear: [100.0, 50.0]      # motor revolutions per joint revolution
  link_encoders:
    enabled: false
  strain_gauges:             # bending strain at x = 0 of each link
    half_thickness: 7.673e-4 # m
    gain: 1.0
    bias: 0.0
    noise_fraction: 0.01     # of reference_strain
    reference_strain: [1.2071e-4, 5.410e-5]   # the paper scenario's peak |strain|
  tip_accelerometers:
    enabled: false
