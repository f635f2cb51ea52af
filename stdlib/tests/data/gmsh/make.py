"""Regenerates the Gmsh test meshes of stdlib/tests/fem_mesh.rs and tests/stdlib_fem.rs.

A 100 x 20 x 20 mm bar (metres), mesh size 10 mm, physical volume 1 "solid", surfaces 11
"fixed" (x = 0) and 12 "top" (z = 20 mm); written by Gmsh (pip install gmsh; these were
made with 4.15.2) as format 4.1 and 2.2, ASCII and binary, first order, and the same mesh
raised to second order as 4.1 ASCII and 2.2 binary.

    python3 make.py
"""
import gmsh

gmsh.initialize()
gmsh.option.setNumber("General.Terminal", 0)
gmsh.model.add("bar")
box = gmsh.model.occ.addBox(0, 0, 0, 0.1, 0.02, 0.02)
gmsh.model.occ.synchronize()
gmsh.model.addPhysicalGroup(3, [box], 1, "solid")
for dim, tag in gmsh.model.getEntities(2):
    x = gmsh.model.occ.getCenterOfMass(dim, tag)
    if abs(x[0]) < 1e-9:
        gmsh.model.addPhysicalGroup(2, [tag], 11, "fixed")
    if abs(x[2] - 0.02) < 1e-9:
        gmsh.model.addPhysicalGroup(2, [tag], 12, "top")
gmsh.option.setNumber("Mesh.MeshSizeMax", 0.01)
gmsh.model.mesh.generate(3)


def write(name, version, binary):
    gmsh.option.setNumber("Mesh.MshFileVersion", version)
    gmsh.option.setNumber("Mesh.Binary", binary)
    gmsh.write(name)


write("bar_v41.msh", 4.1, 0)
write("bar_v41_bin.msh", 4.1, 1)
write("bar_v22.msh", 2.2, 0)
write("bar_v22_bin.msh", 2.2, 1)
gmsh.model.mesh.setOrder(2)
write("bar_o2_v41.msh", 4.1, 0)
write("bar_o2_v22_bin.msh", 2.2, 1)
gmsh.finalize()
