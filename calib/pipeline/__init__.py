"""The stages of one capture: reference resampling, peaks, separation, compensation, objective, likelihood,
uncertainty, distance; the preparation that runs them, and the sweeps of a record."""
