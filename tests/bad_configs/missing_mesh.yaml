name: missing mesh
domain:
  type: gmsh
  file: no_such_mesh.msh
  dim: 2
