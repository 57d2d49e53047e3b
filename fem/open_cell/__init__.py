"""The 1-D wing: the paper's vertical section of a heap (the open cell), its schemes, stepper, run,
checkpoints, adaptive meshes and view.  Imports fem.core and fem.model, never fem.table."""
