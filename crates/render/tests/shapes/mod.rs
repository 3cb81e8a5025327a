//! Scenes built in code for the tests: two-triangle quads, and a scene of
//! given triangles, materials and lights.

use std::path::PathBuf;

use glam::{Vec2, Vec3};
use scene::{Environment, Material, Scene, Triangle};

/// Two triangles over `corners`, wound as they are listed, with flat normals.
pub fn quad(corners: [Vec3; 4], material: u32) -> [Triangle; 2] {
    let tri = |a: usize, b: usize, c: usize| {
        let positions = [corners[a], corners[b], corners[c]];
        let normal = (positions[1] - positions[0]).cross(positions[2] - positions[0]).normalize();
        Triangle { positions, normals: [normal; 3], uvs: [[Vec2::ZERO; 3]; 2], tangents: None, material }
    };
    [tri(0, 1, 2), tri(0, 2, 3)]
}

/// A scene of `triangles`, with no textures or camera.
pub fn scene(triangles: Vec<Triangle>, materials: Vec<Material>, environment: Environment) -> Scene {
    Scene {
        source: PathBuf::from("test"),
        triangles,
        materials,
        textures: Vec::new(),
        environment,
        camera: None,
        camera_source: String::new(),
        warnings: Vec::new(),
        files: Vec::new(),
    }
}
