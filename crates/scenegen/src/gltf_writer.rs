//! A minimal glTF 2.0 writer: one binary buffer, meshes instanced by nodes,
//! metallic-roughness materials with PNG textures and alpha masks.

use std::path::Path;

use anyhow::Result;
use glam::{Mat4, Vec3};
use serde_json::{Value, json};

use crate::mesh::Mesh;

#[derive(Default)]
pub struct GltfWriter {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
    meshes: Vec<Value>,
    nodes: Vec<Value>,
    materials: Vec<Value>,
    textures: Vec<Value>,
    images: Vec<Value>,
    triangles: usize,
    /// Triangles per mesh, to count instanced triangles.
    mesh_triangles: Vec<usize>,
}

/// A material: base colour factor and optional texture (by image file name),
/// glTF's metallic and roughness, optional alpha mask from the texture's
/// alpha, optional emission.
pub struct MaterialSpec<'a> {
    pub name: &'a str,
    pub color: [f32; 3],
    pub texture: Option<&'a str>,
    pub metallic: f32,
    pub roughness: f32,
    pub alpha_mask: bool,
    pub emission: [f32; 3],
}

impl<'a> MaterialSpec<'a> {
    /// A fully rough dielectric: glTF's specular layer at roughness 1 over the colour.
    pub fn plain(name: &'a str, color: [f32; 3]) -> Self {
        Self { name, color, texture: None, metallic: 0.0, roughness: 1.0, alpha_mask: false, emission: [0.0; 3] }
    }

    pub fn textured(name: &'a str, texture: &'a str) -> Self {
        Self { texture: Some(texture), ..Self::plain(name, [1.0; 3]) }
    }

    /// A dielectric whose specular layer has this roughness (varnish, polish, plastic).
    pub fn glossy(self, roughness: f32) -> Self {
        Self { roughness, ..self }
    }

    /// A metal of this roughness whose reflectance at normal incidence is the colour.
    pub fn metal(self, roughness: f32) -> Self {
        Self { metallic: 1.0, roughness, ..self }
    }
}

impl GltfWriter {
    pub fn material(&mut self, spec: MaterialSpec) -> usize {
        let mut pbr = json!({
            "baseColorFactor": [spec.color[0], spec.color[1], spec.color[2], 1.0],
            "metallicFactor": spec.metallic,
            "roughnessFactor": spec.roughness
        });
        if let Some(file) = spec.texture {
            let image = match self.images.iter().position(|image| image["uri"] == file) {
                Some(index) => index,
                None => {
                    self.images.push(json!({"uri": file}));
                    self.images.len() - 1
                }
            };
            self.textures.push(json!({"source": image}));
            pbr["baseColorTexture"] = json!({"index": self.textures.len() - 1});
        }
        let mut material = json!({"name": spec.name, "pbrMetallicRoughness": pbr, "doubleSided": true});
        if spec.alpha_mask {
            material["alphaMode"] = json!("MASK");
            material["alphaCutoff"] = json!(0.5);
        }
        if spec.emission.iter().any(|&e| e > 0.0) {
            let peak = spec.emission.iter().cloned().fold(0.0f32, f32::max);
            material["emissiveFactor"] = json!(spec.emission.map(|e| e / peak));
            material["extensions"] = json!({"KHR_materials_emissive_strength": {"emissiveStrength": peak}});
        }
        self.materials.push(material);
        self.materials.len() - 1
    }

    /// A mesh of primitives (geometry, material); returns its index.
    pub fn mesh(&mut self, name: &str, primitives: &[(&Mesh, usize)]) -> usize {
        let mut json_primitives = Vec::new();
        let mut triangles = 0;
        for (mesh, material) in primitives {
            if mesh.indices.is_empty() {
                continue;
            }
            triangles += mesh.triangle_count();
            let positions =
                self.floats(mesh.positions.iter().flat_map(|p| p.to_array()), mesh.positions.len(), "VEC3", true);
            let normals =
                self.floats(mesh.normals.iter().flat_map(|n| n.to_array()), mesh.normals.len(), "VEC3", false);
            let uvs = self.floats(mesh.uvs.iter().flat_map(|uv| uv.to_array()), mesh.uvs.len(), "VEC2", false);
            let indices = self.view(mesh.indices.iter().flat_map(|i| i.to_le_bytes()).collect(), Some(34963));
            self.accessors.push(
                json!({"bufferView": indices, "componentType": 5125, "count": mesh.indices.len(), "type": "SCALAR"}),
            );
            json_primitives.push(json!({
                "attributes": {"POSITION": positions, "NORMAL": normals, "TEXCOORD_0": uvs},
                "indices": self.accessors.len() - 1,
                "material": material
            }));
        }
        self.meshes.push(json!({"name": name, "primitives": json_primitives}));
        self.mesh_triangles.push(triangles);
        self.meshes.len() - 1
    }

    /// Places `mesh` in the scene with `transform`.
    pub fn instance(&mut self, mesh: usize, transform: Mat4) {
        self.nodes.push(json!({"mesh": mesh, "matrix": transform.to_cols_array()}));
        self.triangles += self.mesh_triangles[mesh];
    }

    /// Triangles in the scene once instances are expanded.
    pub fn triangle_count(&self) -> usize {
        self.triangles
    }

    fn floats(&mut self, values: impl Iterator<Item = f32>, count: usize, kind: &str, bounds: bool) -> usize {
        let values: Vec<f32> = values.collect();
        let view = self.view(values.iter().flat_map(|v| v.to_le_bytes()).collect(), Some(34962));
        let mut accessor = json!({"bufferView": view, "componentType": 5126, "count": count, "type": kind});
        if bounds {
            let (mut min, mut max) = (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN));
            for p in values.chunks_exact(3) {
                min = min.min(Vec3::from_slice(p));
                max = max.max(Vec3::from_slice(p));
            }
            accessor["min"] = json!(min.to_array());
            accessor["max"] = json!(max.to_array());
        }
        self.accessors.push(accessor);
        self.accessors.len() - 1
    }

    fn view(&mut self, bytes: Vec<u8>, target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut view = json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(target) = target {
            view["target"] = json!(target);
        }
        self.views.push(view);
        self.bin.extend(bytes);
        self.views.len() - 1
    }

    /// Writes `NAME.gltf` and `NAME.bin` into `folder`.
    pub fn write(self, folder: &Path, name: &str) -> Result<()> {
        let bin_name = format!("{name}.bin");
        files::write(&folder.join(&bin_name), &self.bin)?;
        let node_indices: Vec<usize> = (0..self.nodes.len()).collect();
        let document = json!({
            "asset": {"version": "2.0", "generator": "sppkit scenegen"},
            "extensionsUsed": ["KHR_materials_emissive_strength"],
            "scene": 0,
            "scenes": [{"nodes": node_indices}],
            "nodes": self.nodes,
            "meshes": self.meshes,
            "materials": self.materials,
            "textures": self.textures,
            "images": self.images,
            "buffers": [{"uri": bin_name, "byteLength": self.bin.len()}],
            "bufferViews": self.views,
            "accessors": self.accessors,
        });
        let path = folder.join(format!("{name}.gltf"));
        Ok(files::write(&path, serde_json::to_string(&document)? + "\n")?)
    }
}
