//! A San-Miguel-like courtyard: tiled floor, plastered walls with doorways,
//! tables and chairs, potted plants and trees whose leaves are alpha-masked
//! quads, under a soft overcast sky with a weak sun. Low dynamic range. Two
//! camera paths: `camera.toml` (training, 1000 frames) and
//! `camera-validation.toml` (100 frames over views the first does not take).

use std::path::Path;

use anyhow::Result;
use glam::{Mat4, Quat, Vec3};

use crate::gltf_writer::{GltfWriter, MaterialSpec};
use crate::mesh::Mesh;
use crate::{CameraKeyframe, textures, write_camera, write_environment};

const SIZE: f32 = 20.0;
const WALL_HEIGHT: f32 = 6.0;

/// Deterministic xorshift numbers in [0, 1).
struct Random(u64);

impl Random {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }

    fn range(&mut self, low: f32, high: f32) -> f32 {
        low + (high - low) * self.next()
    }
}

/// `count` leaves in an ellipsoid of radii `radii` centred at `centre`.
fn crown(count: usize, centre: Vec3, radii: Vec3, leaf_size: f32, seed: u64) -> Mesh {
    let mut random = Random(seed);
    let mut mesh = Mesh::default();
    while mesh.indices.len() / 6 < count {
        let p = Vec3::new(random.range(-1.0, 1.0), random.range(-1.0, 1.0), random.range(-1.0, 1.0));
        // Leaves gather towards the crown's surface, as on a real tree.
        if p.length() > 1.0 || p.length() < 0.55 {
            continue;
        }
        let rotation = Quat::from_euler(
            glam::EulerRot::YXZ,
            random.range(0.0, std::f32::consts::TAU),
            random.range(-1.2, 1.2),
            random.range(-0.8, 0.8),
        );
        mesh.leaf(centre + p * radii, rotation, leaf_size * random.range(0.7, 1.3));
    }
    mesh
}

fn chair() -> Mesh {
    let mut mesh = Mesh::default();
    mesh.cuboid(Vec3::new(-0.22, 0.44, -0.22), Vec3::new(0.22, 0.48, 0.22), 1.0, false);
    mesh.cuboid(Vec3::new(-0.22, 0.48, 0.18), Vec3::new(0.22, 0.95, 0.22), 1.0, false);
    for (x, z) in [(-0.19, -0.19), (0.19, -0.19), (-0.19, 0.19), (0.19, 0.19)] {
        mesh.cylinder(Vec3::new(x, 0.0, z), 0.02, 0.44, 10);
    }
    mesh
}

pub fn generate(folder: &Path) -> Result<usize> {
    textures::tiles(&folder.join("terracotta.png"), [0.5, 0.22, 0.12], [0.45, 0.2, 0.11], 4, 21)?;
    textures::plaster(&folder.join("wall.png"), [0.75, 0.62, 0.45], 22)?;
    textures::wood(&folder.join("wood.png"), 23)?;
    textures::plaster(&folder.join("bark.png"), [0.22, 0.16, 0.11], 24)?;
    textures::plaster(&folder.join("pot.png"), [0.55, 0.3, 0.18], 25)?;
    textures::leaf(&folder.join("leaf.png"), [0.09, 0.22, 0.05], 26)?;
    textures::leaf(&folder.join("leaf-light.png"), [0.2, 0.32, 0.07], 27)?;

    let mut gltf = GltfWriter::default();
    let floor_material = gltf.material(MaterialSpec::textured("terracotta", "terracotta.png").glossy(0.8));
    let wall_material = gltf.material(MaterialSpec::textured("wall", "wall.png"));
    let wood_material = gltf.material(MaterialSpec::textured("wood", "wood.png").glossy(0.4));
    let bark_material = gltf.material(MaterialSpec::textured("bark", "bark.png"));
    let pot_material = gltf.material(MaterialSpec::textured("pot", "pot.png"));
    let iron_material = gltf.material(MaterialSpec::plain("wrought iron", [0.53, 0.51, 0.49]).metal(0.35));
    let leaf_materials = ["leaf.png", "leaf-light.png"].map(|file| {
        gltf.material(MaterialSpec { alpha_mask: true, ..MaterialSpec::textured(file, file).glossy(0.55) })
    });

    // Floor and four walls, each with two doorways, and a dark doorway recess.
    let mut floor = Mesh::default();
    floor.cuboid(Vec3::new(-0.5, -0.3, -0.5), Vec3::new(SIZE + 0.5, 0.0, SIZE + 0.5), 0.5, false);
    let mut walls = Mesh::default();
    let thickness = 0.4;
    for side in 0..4 {
        let turn = Mat4::from_rotation_translation(
            Quat::from_rotation_y(side as f32 * std::f32::consts::FRAC_PI_2),
            Vec3::new(SIZE / 2.0, 0.0, SIZE / 2.0),
        );
        let mut wall = Mesh::default();
        let (left, right) = (-SIZE / 2.0, SIZE / 2.0);
        let doors = [(-5.0, -3.6), (3.0, 4.4)];
        let mut x = left;
        for (door_start, door_end) in doors {
            wall.cuboid(
                Vec3::new(x, 0.0, -SIZE / 2.0 - thickness),
                Vec3::new(door_start, WALL_HEIGHT, -SIZE / 2.0),
                0.5,
                false,
            );
            wall.cuboid(
                Vec3::new(door_start, 2.6, -SIZE / 2.0 - thickness),
                Vec3::new(door_end, WALL_HEIGHT, -SIZE / 2.0),
                0.5,
                false,
            );
            // A screen wall behind each doorway, so it opens onto a wall, not the horizon.
            wall.cuboid(
                Vec3::new(door_start, 0.0, -SIZE / 2.0 - thickness - 1.5),
                Vec3::new(door_end, 2.6, -SIZE / 2.0 - thickness - 1.2),
                0.5,
                false,
            );
            x = door_end;
        }
        wall.cuboid(Vec3::new(x, 0.0, -SIZE / 2.0 - thickness), Vec3::new(right, WALL_HEIGHT, -SIZE / 2.0), 0.5, false);
        walls.append(&wall.transformed(turn));
    }
    let structure = gltf.mesh("structure", &[(&floor, floor_material), (&walls, wall_material)]);
    gltf.instance(structure, Mat4::IDENTITY);

    // Trees: a trunk and one of two crowns of 25,000 leaves, turned and scaled.
    let mut trunk = Mesh::default();
    trunk.cylinder(Vec3::ZERO, 0.18, 3.2, 24);
    let crowns = [
        crown(25_000, Vec3::new(0.0, 4.3, 0.0), Vec3::new(2.2, 1.6, 2.2), 0.16, 31),
        crown(25_000, Vec3::new(0.0, 4.6, 0.0), Vec3::new(1.8, 2.0, 1.9), 0.15, 32),
    ];
    let trees = [0, 1].map(|i| gltf.mesh("tree", &[(&trunk, bark_material), (&crowns[i], leaf_materials[i])]));
    let tree_spots =
        [(4.0, 4.5), (15.5, 4.0), (4.5, 15.5), (16.0, 16.0), (10.0, 10.0), (9.0, 3.2), (3.2, 10.5), (16.8, 10.0)];
    let mut random = Random(41);
    for (i, (x, z)) in tree_spots.into_iter().enumerate() {
        let transform = Mat4::from_scale_rotation_translation(
            Vec3::splat(random.range(0.85, 1.15)),
            Quat::from_rotation_y(random.range(0.0, std::f32::consts::TAU)),
            Vec3::new(x, 0.0, z),
        );
        gltf.instance(trees[i % 2], transform);
    }

    // Potted plants along the walls.
    let mut pot = Mesh::default();
    pot.cylinder(Vec3::ZERO, 0.3, 0.55, 24);
    let bush = crown(4_000, Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.45, 0.5, 0.45), 0.1, 33);
    let plant = gltf.mesh("potted plant", &[(&pot, pot_material), (&bush, leaf_materials[1])]);
    for i in 0..16 {
        let t = (i as f32 + 0.5) / 16.0;
        let (x, z) = match i % 4 {
            0 => (0.8, t * SIZE),
            1 => (SIZE - 0.8, t * SIZE),
            2 => (t * SIZE, 0.8),
            _ => (t * SIZE, SIZE - 0.8),
        };
        gltf.instance(plant, Mat4::from_rotation_translation(Quat::from_rotation_y(i as f32), Vec3::new(x, 0.0, z)));
    }

    // Round tables with four chairs each.
    let mut table_top = Mesh::default();
    table_top.cylinder(Vec3::new(0.0, 0.72, 0.0), 0.5, 0.04, 40);
    let mut table_iron = Mesh::default();
    table_iron.cylinder(Vec3::ZERO, 0.04, 0.72, 12);
    table_iron.cylinder(Vec3::ZERO, 0.3, 0.03, 24);
    let table = gltf.mesh("table", &[(&table_top, wood_material), (&table_iron, iron_material)]);
    let chair_mesh = chair();
    let chair = gltf.mesh("chair", &[(&chair_mesh, iron_material)]);
    for (x, z) in [(7.0, 7.0), (13.0, 7.5), (7.5, 13.0), (13.0, 13.0), (10.0, 5.8), (5.8, 7.0)] {
        gltf.instance(table, Mat4::from_translation(Vec3::new(x, 0.0, z)));
        for k in 0..4 {
            let angle = k as f32 * std::f32::consts::FRAC_PI_2 + 0.3;
            let offset = Vec3::new(angle.sin(), 0.0, angle.cos()) * 0.8;
            gltf.instance(
                chair,
                Mat4::from_rotation_translation(Quat::from_rotation_y(angle), Vec3::new(x, 0.0, z) + offset),
            );
        }
    }
    let triangles = gltf.triangle_count();
    gltf.write(folder, "courtyard")?;

    // Overcast: the sky does most of the lighting; a weak, low sun.
    write_environment(folder, [1.0, 1.0, 1.05], Some(([-0.4, 0.8, 0.3], [1.5, 1.4, 1.2])))?;

    // Training: a slow loop through the court at eye height, 1000 frames.
    let loop_points = [
        ([2.5, 1.6, 2.5], [10.0, 2.0, 10.0]),
        ([8.0, 1.5, 2.0], [12.0, 2.5, 9.0]),
        ([13.0, 1.7, 2.8], [10.0, 1.5, 8.0]),
        ([17.5, 1.6, 6.0], [12.0, 3.0, 12.0]),
        ([17.0, 1.5, 11.5], [9.0, 1.2, 12.0]),
        ([17.5, 1.8, 17.0], [11.0, 2.5, 11.0]),
        ([12.0, 1.6, 17.8], [8.0, 1.5, 12.0]),
        ([6.0, 1.5, 17.5], [9.0, 2.8, 9.0]),
        ([2.2, 1.7, 13.0], [10.0, 1.5, 13.0]),
        ([2.0, 1.6, 7.0], [12.0, 2.0, 6.0]),
        ([5.5, 1.5, 5.0], [14.0, 1.8, 14.0]),
        ([9.0, 1.6, 8.2], [16.0, 2.0, 12.0]),
        ([11.5, 1.7, 11.8], [4.0, 2.2, 14.0]),
        ([8.0, 1.5, 15.0], [4.0, 1.0, 4.0]),
        ([4.5, 1.6, 10.0], [16.0, 2.5, 4.0]),
        ([6.0, 1.6, 5.5], [16.0, 1.5, 16.0]),
        ([10.0, 1.7, 4.5], [10.0, 3.0, 16.0]),
        ([14.5, 1.5, 8.5], [3.0, 2.0, 9.0]),
        ([15.0, 1.6, 14.0], [5.0, 1.5, 5.0]),
        ([10.5, 1.6, 16.0], [10.0, 2.0, 2.0]),
        ([5.0, 1.5, 12.0], [15.0, 2.0, 3.0]),
    ];
    let training: Vec<CameraKeyframe> = loop_points
        .iter()
        .enumerate()
        .map(|(i, &(position, look_at))| CameraKeyframe { frame: (i as u32 * 50).min(999), position, look_at })
        .collect();
    write_camera(folder, "camera.toml", 50.0, &training)?;
    // Validation: from high in a corner, looking down over the court, then
    // low among the tables; heights and directions the loop never takes.
    let validation = [
        CameraKeyframe { frame: 0, position: [0.8, 5.2, 0.8], look_at: [9.0, 0.5, 8.0] },
        CameraKeyframe { frame: 33, position: [2.0, 4.6, 0.9], look_at: [12.0, 0.5, 9.0] },
        CameraKeyframe { frame: 66, position: [11.0, 0.6, 9.8], look_at: [7.0, 0.9, 6.0] },
        CameraKeyframe { frame: 99, position: [12.5, 0.5, 10.5], look_at: [6.0, 1.2, 13.0] },
    ];
    write_camera(folder, "camera-validation.toml", 50.0, &validation)?;
    Ok(triangles)
}
