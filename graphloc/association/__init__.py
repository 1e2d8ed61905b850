"""Association: which map features may be seen from a pose, and which measurement is which."""
