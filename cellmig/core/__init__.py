"""Physics-free finite-element machinery on PETSc: meshes, elements, fields, the pointwise
assembler, time stepping, output and registries. Nothing here knows about cells."""
