"""Write the two ASCII STL walls of in.bed (run once, in this folder: python make_meshes.py).

cylinder.stl: the side wall, radius 0.05 m (vertices on the circle), axis z, 0 <= z <= 0.3 m,
              NSEG flat facets around (each split into two triangles), normals pointing inwards.
bottom.stl:   the bottom plate z = 0, a square of side 0.11 m (two triangles), normal +z.
"""
import math

NSEG = 72
R, H, HALF = 0.05, 0.3, 0.055


def facet(normal, a, b, c):
    fmt = lambda v: " ".join(f"{x:.7g}" for x in v)
    return (f"facet normal {fmt(normal)}\nouter loop\nvertex {fmt(a)}\nvertex {fmt(b)}\nvertex {fmt(c)}\n"
            "endloop\nendfacet\n")


with open("cylinder.stl", "w") as f:
    f.write("solid cylinder\n")
    for k in range(NSEG):
        t0, t1 = 2 * math.pi * k / NSEG, 2 * math.pi * (k + 1) / NSEG
        tm = 0.5 * (t0 + t1)
        n = (-math.cos(tm), -math.sin(tm), 0.0)
        p0, p1 = (R * math.cos(t0), R * math.sin(t0)), (R * math.cos(t1), R * math.sin(t1))
        # counter-clockwise seen from inside (normal towards the axis)
        f.write(facet(n, (*p0, 0.0), (*p0, H), (*p1, H)))
        f.write(facet(n, (*p0, 0.0), (*p1, H), (*p1, 0.0)))
    f.write("endsolid cylinder\n")

with open("bottom.stl", "w") as f:
    f.write("solid bottom\n")
    a, b, c, d = (-HALF, -HALF, 0.0), (HALF, -HALF, 0.0), (HALF, HALF, 0.0), (-HALF, HALF, 0.0)
    f.write(facet((0.0, 0.0, 1.0), a, b, c))
    f.write(facet((0.0, 0.0, 1.0), a, c, d))
    f.write("endsolid bottom\n")
