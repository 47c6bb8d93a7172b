"""State estimator of the flexible arm (the full state the controllers use) from its sensors."""
