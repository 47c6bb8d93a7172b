# De Luca & Siciliano (1991) payload inertia, otherwise Table I.
arm:
  I_p: 0.0005
