"""Renders NVIDIA's glTF Cornell box through sppkit's glTF loader and, flattened
to OBJ + MTL by an independent glTF reader (trimesh), through sppkit's OBJ
loader, and compares the two images.

trimesh applies the node matrices (non-uniform scales included) to the
positions, and this script the inverse transposes to the normals; materials
come from the glTF's own JSON: base colour as Kd, emissive factor as Ke, and
metallic, roughness and KHR_materials_ior as MTL's PBR statements Pm, Pr and
Ni, which sppkit reads as the same metallic-roughness model. Where
sppkit does not render a glTF material as OBJ can say it, a copy of the glTF
is made to agree first: the glass sphere (alphaMode BLEND, alpha 0.05, a
stochastic cut-out in sppkit, which MTL cannot express) becomes opaque in
both. Both render the glTF camera (written as a camera.toml for both), one
bounce, with the same seeds. Prints, per channel, the relative error of the
image mean and the mean relative error over 16x16-pixel blocks, beside the
same figures between two seeds of the glTF render (the noise level).

    python3 bench/crosscheck_gltf_obj.py --size 128 --spp 256
"""

import argparse
import json
import math
import os
import shutil
import sys
import tempfile

sys.path.insert(0, os.path.dirname(__file__))
from crosscheck_mitsuba import compare, read_rgb, render_sppkit  # noqa: E402
from mitsuba_scene import import_mitsuba  # noqa: E402
from skips import SHARED_SCENES, skip  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE = os.path.join(REPO, "..", "shared", "scenes-ext", "cornell-box-gltf-nvidia", "cornellBox.gltf")


def agreeing_gltf(source, work):
    """A copy of the glTF whose materials OBJ can express."""
    with open(source) as f:
        document = json.load(f)
    for material in document["materials"]:
        if material.get("alphaMode") == "BLEND":
            material["alphaMode"] = "OPAQUE"
    directory = os.path.join(work, "gltf")
    os.makedirs(directory)
    for buffer in document["buffers"]:
        shutil.copy(os.path.join(os.path.dirname(source), buffer["uri"]), directory)
    path = os.path.join(directory, "cornellBox.gltf")
    with open(path, "w") as f:
        json.dump(document, f)
    return path, document


def camera_toml(document, path):
    """The glTF's camera node (a translation along +z looking down -z) as a camera.toml."""
    import numpy as np

    node = next(n for n in document["nodes"] if "camera" in n)
    matrix = np.array(node["matrix"], dtype=np.float64).reshape(4, 4).T
    if not np.allclose(matrix[:3, :3], np.eye(3)):
        raise SystemExit("the camera node is expected to be a pure translation")
    x, y, z = (float(v) for v in matrix[:3, 3])
    yfov = document["cameras"][node["camera"]]["perspective"]["yfov"]
    with open(path, "w") as f:
        f.write(f"fov_y_deg = {math.degrees(yfov)!r}\n\n[[key]]\nframe = 0\n")
        f.write(f"position = [{x!r}, {y!r}, {z!r}]\nlook_at = [{x!r}, {y!r}, {z - 1.0!r}]\n")


def write_obj(trimesh, gltf_path, document, directory):
    """World-space triangles from trimesh, one OBJ group and MTL material per node."""
    import numpy as np

    os.makedirs(directory)
    scene = trimesh.load(gltf_path, force="scene", process=False)
    nodes = {n.get("name"): n for n in document["nodes"]}
    obj, mtl = ["mtllib scene.mtl"], []
    vertex_base = 1
    for node_name in sorted(scene.graph.nodes_geometry):
        transform, geometry_name = scene.graph[node_name]
        mesh = scene.geometry[geometry_name]
        primitive = document["meshes"][nodes[node_name]["mesh"]]["primitives"][0]
        material = document["materials"][primitive["material"]]
        pbr = material.get("pbrMetallicRoughness", {})
        base = pbr.get("baseColorFactor", [1.0, 1.0, 1.0, 1.0])
        emissive = material.get("emissiveFactor", [0.0, 0.0, 0.0])
        ior = material.get("extensions", {}).get("KHR_materials_ior", {}).get("ior", 1.5)
        if "KHR_materials_specular" in material.get("extensions", {}) or "normalTexture" in material:
            raise SystemExit(f"{gltf_path}: material {primitive['material']} has what MTL's PBR statements cannot say")
        mtl += [f"newmtl {node_name}", "Kd {} {} {}".format(*map(repr, base[:3])),
                "Ke {} {} {}".format(*map(repr, emissive)),
                f"Pm {pbr.get('metallicFactor', 1.0)!r}", f"Pr {pbr.get('roughnessFactor', 1.0)!r}", f"Ni {ior!r}"]
        linear = transform[:3, :3]
        positions = np.asarray(mesh.vertices) @ linear.T + transform[:3, 3]
        normals = np.asarray(mesh.vertex_normals) @ np.linalg.inv(linear)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        obj += [f"o {node_name}", f"usemtl {node_name}"]
        obj += ["v {:.9g} {:.9g} {:.9g}".format(*p) for p in positions]
        obj += ["vn {:.9g} {:.9g} {:.9g}".format(*n) for n in normals]
        for face in np.asarray(mesh.faces):
            a, b, c = (int(i) + vertex_base for i in face)
            obj.append(f"f {a}//{a} {b}//{b} {c}//{c}")
        vertex_base += len(positions)
    with open(os.path.join(directory, "scene.obj"), "w") as f:
        f.write("\n".join(obj) + "\n")
    with open(os.path.join(directory, "scene.mtl"), "w") as f:
        f.write("\n".join(mtl) + "\n")
    return os.path.join(directory, "scene.obj")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default=SCENE)
    parser.add_argument("--size", type=int, default=128, help="image width; the height is 3/4 of it")
    parser.add_argument("--spp", type=int, default=256)
    parser.add_argument("--sppkit", default=os.path.join(REPO, "target", "release", "sppkit"))
    parser.add_argument("--max-error", type=float,
                        help="fail unless every channel's relative error of the mean is below this")
    parser.add_argument("--skip-if-missing", action="store_true",
                        help="exit successfully, with a message, without trimesh, Mitsuba (to read EXR) or the scene")
    args = parser.parse_args()

    try:
        import trimesh

        mi = import_mitsuba("scalar_rgb")
        if not os.path.exists(args.scene):
            raise ImportError(f"{args.scene} is absent (../shared is not here)")
    except ImportError as err:
        if args.skip_if_missing:
            skip(f"the glTF/OBJ Cornell box comparison: {err}",
                 lack=SHARED_SCENES if not os.path.exists(args.scene) else None)
            return
        raise
    with tempfile.TemporaryDirectory() as work:
        gltf_path, document = agreeing_gltf(args.scene, work)
        camera = os.path.join(work, "camera.toml")
        camera_toml(document, camera)
        obj_path = write_obj(trimesh, gltf_path, document, os.path.join(work, "obj"))
        def render(scene, seed, out):
            return read_rgb(mi, render_sppkit(args.sppkit, scene, args.size, args.spp, seed, os.path.join(work, out),
                                              height=args.size * 3 // 4, extra=("--camera", camera)))

        from_gltf = render(gltf_path, 1, "a")
        from_gltf_again = render(gltf_path, 2, "b")
        from_obj = render(obj_path, 1, "c")

    mean_rel, block_rel = compare(from_obj, from_gltf)
    noise_mean_rel, noise_block_rel = compare(from_gltf_again, from_gltf)
    result = {
        "size": [args.size, args.size * 3 // 4],
        "spp": args.spp,
        "mean_gltf": from_gltf.mean(axis=(0, 1)).tolist(),
        "mean_obj": from_obj.mean(axis=(0, 1)).tolist(),
        "relative_error_of_mean": mean_rel,
        "mean_relative_error_16x16_blocks": block_rel,
        "same_figures_between_two_gltf_seeds": {
            "relative_error_of_mean": noise_mean_rel,
            "mean_relative_error_16x16_blocks": noise_block_rel,
        },
    }
    print(json.dumps(result, indent=2))
    if args.max_error is not None and max(mean_rel) >= args.max_error:
        raise SystemExit(f"the glTF and OBJ renders disagree: relative error of the mean {mean_rel} >= {args.max_error}")


if __name__ == "__main__":
    main()
