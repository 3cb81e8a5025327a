//! MikkTSpace tangents for normal-mapped triangles whose file gives none, as
//! glTF asks of a loader ("SHOULD calculate tangents using default MikkTSpace
//! algorithms"), through bevy_mikktspace (a port checked against the
//! reference C implementation).

use bevy_mikktspace::{Geometry, TangentSpace};

use crate::{Material, Triangle};

/// The triangles to give tangents, with the UV set each one's normal map reads.
struct NormalMapped<'a> {
    triangles: &'a mut [Triangle],
    faces: Vec<(usize, usize)>,
    tangents: Vec<[[f32; 4]; 3]>,
}

impl Geometry for NormalMapped<'_> {
    fn num_faces(&self) -> usize {
        self.faces.len()
    }

    fn num_vertices_of_face(&self, _face: usize) -> usize {
        3
    }

    fn position(&self, face: usize, vert: usize) -> [f32; 3] {
        self.triangles[self.faces[face].0].positions[vert].to_array()
    }

    fn normal(&self, face: usize, vert: usize) -> [f32; 3] {
        self.triangles[self.faces[face].0].normals[vert].to_array()
    }

    fn tex_coord(&self, face: usize, vert: usize) -> [f32; 2] {
        let (triangle, uv_set) = self.faces[face];
        let uv = self.triangles[triangle].uvs[uv_set][vert];
        // MikkTSpace's v runs up the image, as normal textures' green does;
        // the scene's v runs down it.
        [uv.x, 1.0 - uv.y]
    }

    fn set_tangent(&mut self, tangent_space: Option<TangentSpace>, face: usize, vert: usize) {
        if let Some(space) = tangent_space {
            self.tangents[face][vert] = space.tangent_encoded();
        }
    }
}

/// Gives MikkTSpace tangents to every triangle whose material has a normal map
/// and whose file gave no tangents. Where MikkTSpace finds no frame (degenerate
/// UVs), a triangle keeps none, and the renderer derives one from its UVs.
pub(crate) fn generate(triangles: &mut [Triangle], materials: &[Material]) {
    let faces: Vec<(usize, usize)> = triangles
        .iter()
        .enumerate()
        .filter(|(_, triangle)| triangle.tangents.is_none())
        .filter_map(|(index, triangle)| {
            let map = materials[triangle.material as usize].normal_texture?;
            Some((index, map.texture.uv_set as usize))
        })
        .collect();
    if faces.is_empty() {
        return;
    }
    let tangents = vec![[[0.0; 4]; 3]; faces.len()];
    let mut geometry = NormalMapped { triangles, faces, tangents };
    if bevy_mikktspace::generate_tangents(&mut geometry).is_err() {
        return;
    }
    let NormalMapped { triangles, faces, tangents } = geometry;
    for ((index, _), tangents) in faces.into_iter().zip(tangents) {
        if tangents.iter().all(|t| t[..3] != [0.0; 3]) {
            triangles[index].tangents = Some(tangents);
        }
    }
}
