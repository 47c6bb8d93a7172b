# The paper's Table I (Subudhi & Morris), both links identical, SI units.
# zeta and J_h are not in the paper: our documented extensions.
arm:
  rho: 0.2          # link mass per unit length [kg/m]
  EI: 1.0           # flexural rigidity [N m^2]
  length: 0.5       # link length [m]
  I_r: 0.02         # rotor inertia [kg m^2]
  gear_ratio: 1.0   # N [-]
  k_s: 100.0        # joint spring constant [N m/rad]
  m_p: 0.1          # payload mass [kg]
  I_p: 0.005        # payload inertia [kg m^2] (De Luca & Siciliano 1991 used 0.0005)
  modes: 2          # assumed modes per link (simulation), 1..4
  zeta: 0.01        # modal damping ratio of each link mode [-]
  J_h: 0.0          # link-side hub inertia [kg m^2]
