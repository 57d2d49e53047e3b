"""Independent codes fem is measured against (not used by a run): a numpy finite-volume code and a
PyClaw one for the open cell (PyClaw optional), and a Cartesian finite-volume code for the tables."""
