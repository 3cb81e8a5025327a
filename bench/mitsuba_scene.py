"""Builds a Mitsuba 3 scene from an sppkit OBJ scene folder, for cross-checks
and speed comparisons.

Mitsuba's OBJ loader ignores .mtl files, so the OBJ is split into one shape per
material. Faces keep their winding; normals are flat (`face_normals`), as sppkit
uses for files without `vn`. Emissive materials (MTL `Ke`) become area
emitters, `scene.toml`'s sky a constant emitter. The camera is the first key of
`camera.toml`, with the field of view over the image height.

`materials` says how the MTL materials become Mitsuba's BSDFs:

- `crosscheck` (the default): diffuse, except white conductors (MTL `Pm 1`
  with `Kd 1 1 1`), which become Mitsuba's `roughconductor` with GGX, alpha =
  `Pr` squared, visible-normal sampling and no Fresnel term (`material
  none`): sppkit's Schlick term with f0 = 1 is 1 as well, so the two agree
  where their microfacet models do. Anything else is refused.
- `diffuse`: every material Lambertian in its `Kd` (sppkit's `--materials
  diffuse` on an MTL without textures).
- `diffuse-textured`: Lambertian in its `map_Kd` where it has one (a bilinear
  `bitmap`, the texture coordinates kept).
- `principled`: Mitsuba's counterpart of sppkit's glTF metallic-roughness
  reading of the MTL, for speed comparisons of glossy, textured scenes:
  `principled` with the base colour (`map_Kd` or `Kd`), roughness `Pr`,
  metallic `Pm` and the dielectric f0 of `Ni` (`specular` = f0 / 0.08),
  inside `normalmap` where the material has `norm`. Not the same model as
  sppkit's (Disney's lobes against a GGX layer over a Lambertian base), and
  `map_d` cut-outs are left out (Mitsuba's `mask` would pass camera and bounce
  rays through them but not shadow rays), so it is the same kind of work, not
  the same image.
"""

import os
import sys
import tomllib
from collections import defaultdict

LLVM_CANDIDATES = [
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1",
    "/usr/lib/llvm-19/lib/libLLVM.so.19.1",
]


def import_mitsuba(variant):
    """Mitsuba's llvm variants need LLVM 19 on Debian 12 (its LLVM 15 aborts)."""
    if variant.startswith("llvm") and "DRJIT_LIBLLVM_PATH" not in os.environ:
        found = next((c for c in LLVM_CANDIDATES if os.path.exists(c)), None)
        if found:
            os.environ["DRJIT_LIBLLVM_PATH"] = found
        else:
            # Dr.Jit then loads the system's default libLLVM, which on Debian
            # 12 (LLVM 14 or 15) aborts mid-render with a dump of LLVM's IR.
            print(f"warning: Mitsuba's {variant} variant wants LLVM 19, not found at "
                  f"{' or '.join(LLVM_CANDIDATES)}; on Debian, `apt-get install libllvm19`, "
                  "or set DRJIT_LIBLLVM_PATH to a libLLVM.so", file=sys.stderr)
    import mitsuba as mi

    mi.set_variant(variant)
    return mi


def read_mtl(path):
    materials, current = {}, None
    folder = os.path.dirname(path)
    with open(path) as f:
        for line in f:
            words = line.split()
            if not words or words[0].startswith("#"):
                continue
            if words[0] == "newmtl":
                current = materials.setdefault(words[1], {"Kd": [0.8, 0.8, 0.8], "Ke": None})
            elif current is None:
                continue
            elif words[0] == "map_Kd":
                current["map_Kd"] = os.path.join(folder, " ".join(words[1:]))
            elif words[0] in ("norm", "map_d"):
                # `norm -bm 1.0 file`: the file is the last word.
                current[words[0]] = os.path.join(folder, words[-1])
            elif words[0] in ("Kd", "Ke"):
                current[words[0]] = [float(x) for x in words[1:4]]
            elif words[0] in ("Pm", "Pr", "Ni"):
                current[words[0]] = float(words[1])
            elif words[0] in ("Ks", "Ns", "map_Ks", "map_Bump", "bump"):
                current.setdefault("unsupported", []).append(words[0])
    return materials


MATERIALS = ("crosscheck", "diffuse", "diffuse-textured", "principled")
# The readings that read `map_Kd`, and so keep the faces' texture coordinates.
TEXTURED = ("diffuse-textured", "principled")


def base_colour(material, materials):
    """The material's `map_Kd` as a bilinear bitmap where the reading
    `materials` is TEXTURED and it has one, else its `Kd`."""
    if materials in TEXTURED and "map_Kd" in material:
        return {"type": "bitmap", "filename": material["map_Kd"]}
    return {"type": "rgb", "value": material["Kd"]}


def bsdf_of(name, material, materials):
    """Mitsuba's BSDF for an MTL material in the reading `materials` (see the
    module's docstring)."""
    if materials in ("diffuse", "diffuse-textured"):
        return {"type": "diffuse", "reflectance": base_colour(material, materials)}
    if materials == "principled":
        ior = material.get("Ni", 1.5)
        bsdf = {
            "type": "principled",
            "base_color": base_colour(material, materials),
            "roughness": material.get("Pr", 1.0),
            "metallic": material.get("Pm", 0.0),
            "specular": ((ior - 1) / (ior + 1)) ** 2 / 0.08,
        }
        if "norm" in material:
            bsdf = {"type": "normalmap", "normalmap": {"type": "bitmap", "filename": material["norm"], "raw": True},
                    "bsdf": bsdf}
        return bsdf
    unsupported = material.get("unsupported", []) + (["norm"] if "norm" in material else [])
    if unsupported:
        raise SystemExit(f"material {name}: {', '.join(unsupported)} has no Mitsuba counterpart here")
    if "Pm" not in material and "Pr" not in material:
        return {"type": "diffuse", "reflectance": {"type": "rgb", "value": material["Kd"]}}
    if material.get("Pm") != 1.0 or material["Kd"] != [1.0, 1.0, 1.0]:
        raise SystemExit(f"material {name}: only white conductors (Pm 1, Kd 1 1 1) have a Mitsuba counterpart here")
    return {
        "type": "roughconductor",
        "distribution": "ggx",
        "alpha": material.get("Pr", 1.0) ** 2,
        "material": "none",
        "specular_reflectance": {"type": "rgb", "value": [1.0, 1.0, 1.0]},
        "sample_visible": True,
    }


def one_based(index, count):
    """An OBJ index as a 1-based one, where negative indices count back from
    the `count` elements read so far."""
    return index if index > 0 else count + 1 + index


def split_obj_by_material(obj_path, out_dir, textures=False):
    """Writes one OBJ per material, with its faces' texture coordinates where
    `textures`; returns {material: path}."""
    positions, uvs, faces, material = [], [], defaultdict(list), None
    mtllib = None
    with open(obj_path) as f:
        for line in f:
            words = line.split()
            if not words:
                continue
            if words[0] == "v":
                positions.append(words[1:4])
            elif words[0] == "vt":
                uvs.append(words[1:3])
            elif words[0] == "usemtl":
                material = words[1]
            elif words[0] == "mtllib":
                mtllib = words[1]
            elif words[0] == "f":
                corners = [w.split("/") for w in words[1:]]
                indices = [one_based(int(c[0]), len(positions)) for c in corners]
                uv_indices = None
                if textures and all(len(c) > 1 and c[1] for c in corners):
                    uv_indices = [one_based(int(c[1]), len(uvs)) for c in corners]
                faces[material].append((indices, uv_indices))
    paths = {}
    for name, face_list in faces.items():
        used = sorted({i for face, _ in face_list for i in face})
        remap = {old: new + 1 for new, old in enumerate(used)}
        used_uvs = sorted({i for _, face_uvs in face_list for i in face_uvs or ()})
        remap_uv = {old: new + 1 for new, old in enumerate(used_uvs)}
        path = os.path.join(out_dir, f"m-{name}.obj")
        with open(path, "w") as f:
            for old in used:
                f.write("v %s %s %s\n" % tuple(positions[old - 1]))
            for old in used_uvs:
                f.write("vt %s %s\n" % tuple(uvs[old - 1]))
            for face, face_uvs in face_list:
                if face_uvs:
                    f.write("f " + " ".join(f"{remap[i]}/{remap_uv[t]}" for i, t in zip(face, face_uvs)) + "\n")
                else:
                    f.write("f " + " ".join(str(remap[i]) for i in face) + "\n")
        paths[name] = path
    mtl = read_mtl(os.path.join(os.path.dirname(obj_path), mtllib)) if mtllib else {}
    return paths, mtl


def scene_dict(scene_dir, work_dir, width, height, spp, max_depth=3, materials="crosscheck"):
    """Mitsuba's scene for an sppkit OBJ folder, its materials read as
    `materials` says (one of MATERIALS)."""
    assert materials in MATERIALS, f"materials must be one of {MATERIALS}, not {materials}"
    textures = materials in TEXTURED
    obj = sorted(f for f in os.listdir(scene_dir) if f.endswith(".obj") and not f.startswith("m-"))
    assert len(obj) == 1, f"{scene_dir}: expected one .obj, found {obj}"
    shapes, mtl = split_obj_by_material(os.path.join(scene_dir, obj[0]), work_dir, textures)
    with open(os.path.join(scene_dir, "camera.toml"), "rb") as f:
        camera = tomllib.load(f)
    key = min(camera["key"], key=lambda k: k["frame"])
    import mitsuba as mi

    scene = {
        "type": "scene",
        "integrator": {"type": "path", "max_depth": max_depth},
        "sensor": {
            "type": "perspective",
            "fov": camera["fov_y_deg"],
            "fov_axis": "y",
            "to_world": mi.ScalarTransform4f().look_at(
                origin=key["position"], target=key["look_at"], up=key.get("up", [0, 1, 0])
            ),
            "sampler": {"type": "independent", "sample_count": spp},
            "film": {
                "type": "hdrfilm",
                "width": width,
                "height": height,
                "rfilter": {"type": "box"},
                "pixel_format": "rgb",
                "component_format": "float32",
            },
        },
    }
    for name, path in shapes.items():
        material = mtl.get(name, {"Kd": [0.8, 0.8, 0.8], "Ke": None})
        shape = {
            "type": "obj",
            "filename": path,
            "face_normals": True,
            "bsdf": bsdf_of(name, material, materials),
        }
        if material["Ke"] and max(material["Ke"]) > 0:
            shape["emitter"] = {"type": "area", "radiance": {"type": "rgb", "value": material["Ke"]}}
        scene[f"shape_{name}"] = shape
    environment = os.path.join(scene_dir, "scene.toml")
    if os.path.exists(environment):
        with open(environment, "rb") as f:
            env = tomllib.load(f)
        if "sun" in env:
            raise SystemExit(f"{environment}: the cross-check does not model the sun")
        if "sky" in env:
            scene["sky"] = {"type": "constant", "radiance": {"type": "rgb", "value": env["sky"]["radiance"]}}
    return scene
