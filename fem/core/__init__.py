"""What the open cell and the tables share: the stepper and its controls, the run template, errors,
the release shim, scene-file reading, output folders, checkpoint primitives and compiled-kernel
helpers.  Imports neither wing."""
