"""The 2-D wing: heaps on tables (gmsh geometry, the scene, the scheme, its compiled stage, the run,
checkpoints, the view and the exact 2-D cases).  Imports fem.core and fem.model, never fem.open_cell."""
