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

# The bar without physical groups (Gmsh then writes every element with its elementary
# entity), mesh size 20 mm, 4.1 ASCII and 2.2 ASCII.
gmsh.initialize()
gmsh.option.setNumber("General.Terminal", 0)
gmsh.model.add("bare")
gmsh.model.occ.addBox(0, 0, 0, 0.1, 0.02, 0.02)
gmsh.model.occ.synchronize()
gmsh.option.setNumber("Mesh.MeshSizeMax", 0.02)
gmsh.model.mesh.generate(3)
write("bar_no_groups_v41.msh", 4.1, 0)
write("bar_no_groups_v22.msh", 2.2, 0)
gmsh.finalize()

# A quarter of a thick-walled tube (inner radius 50 mm, outer 100 mm, 20 mm long), for
# the Lame test of tests/stdlib_fem.rs: physical volume 1, surfaces 21 (inner), 22
# (outer), 23 (x = 0), 24 (y = 0), 25 (z = 0), 26 (z = 20 mm); mesh size 7 mm, 4.1 ASCII,
# first and second order.
gmsh.initialize()
gmsh.option.setNumber("General.Terminal", 0)
gmsh.model.add("tube")
outer = gmsh.model.occ.addCylinder(0, 0, 0, 0, 0, 0.02, 0.1, angle=3.141592653589793 / 2)
inner = gmsh.model.occ.addCylinder(0, 0, 0, 0, 0, 0.02, 0.05, angle=3.141592653589793 / 2)
tube, _ = gmsh.model.occ.cut([(3, outer)], [(3, inner)])
gmsh.model.occ.synchronize()
gmsh.model.addPhysicalGroup(3, [tube[0][1]], 1, "tube")
for dim, tag in gmsh.model.getEntities(2):
    x, y, z = gmsh.model.occ.getCenterOfMass(dim, tag)
    r = (x * x + y * y) ** 0.5
    if abs(z) < 1e-9:
        gmsh.model.addPhysicalGroup(2, [tag], 25, "z0")
    elif abs(z - 0.02) < 1e-9:
        gmsh.model.addPhysicalGroup(2, [tag], 26, "z1")
    elif abs(x) < 1e-9:
        gmsh.model.addPhysicalGroup(2, [tag], 23, "x0")
    elif abs(y) < 1e-9:
        gmsh.model.addPhysicalGroup(2, [tag], 24, "y0")
    elif r < 0.075:
        gmsh.model.addPhysicalGroup(2, [tag], 21, "inner")
    else:
        gmsh.model.addPhysicalGroup(2, [tag], 22, "outer")
gmsh.option.setNumber("Mesh.MeshSizeMax", 0.007)
gmsh.model.mesh.generate(3)
write("quarter_tube.msh", 4.1, 0)
# The same mesh raised to second order: its edge nodes on the inner and outer faces lie
# on the cylinders.
gmsh.model.mesh.setOrder(2)
write("quarter_tube_o2.msh", 4.1, 0)
gmsh.finalize()
