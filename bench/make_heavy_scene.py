"""Writes a heavy OBJ scene for benchmarks: the shipped Cornell box with a
grid of finely tessellated spheres on its floor (flat-shaded, no `vn`).

    python3 bench/make_heavy_scene.py OUT_DIR [--spheres 5] [--segments 100]

5 x 5 spheres of (2 x 60 - 2) x 100 triangles each give 295,000 triangles plus the box.
"""

import argparse
import math
import os
import shutil

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORNELL = os.path.join(REPO, "scenes", "cornell-box")


def sphere(center, radius, segments, rings, first_index):
    vertices, faces = [], []
    for ring in range(rings + 1):
        theta = math.pi * ring / rings
        for segment in range(segments):
            phi = 2 * math.pi * segment / segments
            vertices.append((
                center[0] + radius * math.sin(theta) * math.cos(phi),
                center[1] + radius * math.cos(theta),
                center[2] + radius * math.sin(theta) * math.sin(phi),
            ))
    index = lambda ring, segment: first_index + ring * segments + segment % segments
    for ring in range(rings):
        for segment in range(segments):
            a, b = index(ring, segment), index(ring, segment + 1)
            c, d = index(ring + 1, segment + 1), index(ring + 1, segment)
            # Counter-clockwise seen from outside; the pole rows keep one triangle.
            if ring > 0:
                faces.append((a, b, c))
            if ring < rings - 1:
                faces.append((a, c, d))
    return vertices, faces


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out")
    parser.add_argument("--spheres", type=int, default=5, help="spheres per side of the grid")
    parser.add_argument("--segments", type=int, default=100)
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    for name in ("cornell-box.mtl", "camera.toml"):
        shutil.copy(os.path.join(CORNELL, name), args.out)
    with open(os.path.join(CORNELL, "cornell-box.obj")) as f:
        box = f.read()
    box_vertices = sum(1 for line in box.splitlines() if line.startswith("v "))
    lines, next_index, triangles = [box.rstrip("\n"), "o spheres", "usemtl white"], box_vertices + 1, 0
    radius = 0.5 / args.spheres * 0.4
    for i in range(args.spheres):
        for j in range(args.spheres):
            center = (0.05 + (i + 0.5) * 0.45 / args.spheres, radius, 0.05 + (j + 0.5) * 0.45 / args.spheres)
            vertices, faces = sphere(center, radius, args.segments, args.segments * 3 // 5, next_index)
            lines += ["v %.6f %.6f %.6f" % v for v in vertices]
            lines += ["f %d %d %d" % f for f in faces]
            next_index += len(vertices)
            triangles += len(faces)
    with open(os.path.join(args.out, "heavy.obj"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"{args.out}/heavy.obj: {triangles} sphere triangles + the Cornell box")


if __name__ == "__main__":
    main()
