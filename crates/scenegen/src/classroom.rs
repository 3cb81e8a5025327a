//! A classroom lit by a strong low sun through a wall of narrow windows behind
//! the camera's view: the sunlit patches are small and out of sight, so one
//! bounce off them gives rare, very bright 1 spp outliers (the study's Classroom).

use std::path::Path;

use anyhow::Result;
use glam::{Mat4, Vec3};

use crate::gltf_writer::{GltfWriter, MaterialSpec};
use crate::mesh::Mesh;
use crate::{CameraKeyframe, textures, write_camera, write_environment};

const WIDTH: f32 = 9.0;
const DEPTH: f32 = 7.0;
const HEIGHT: f32 = 3.2;
const WALL: f32 = 0.2;

pub fn generate(folder: &Path) -> Result<usize> {
    textures::wood(&folder.join("wood.png"), 1)?;
    textures::plaster(&folder.join("plaster.png"), [0.75, 0.72, 0.65], 2)?;
    textures::chalkboard(&folder.join("chalkboard.png"), 3)?;
    textures::books(&folder.join("books.png"), 4)?;
    textures::tiles(&folder.join("floor.png"), [0.55, 0.5, 0.42], [0.35, 0.3, 0.25], 4, 5)?;

    let mut gltf = GltfWriter::default();
    let floor_material = gltf.material(MaterialSpec::textured("floor", "floor.png").glossy(0.35));
    let wall_material = gltf.material(MaterialSpec::textured("plaster", "plaster.png"));
    let ceiling_material = gltf.material(MaterialSpec::plain("ceiling", [0.8, 0.8, 0.78]));
    let board_material = gltf.material(MaterialSpec::textured("chalkboard", "chalkboard.png").glossy(0.45));
    let wood_material = gltf.material(MaterialSpec::textured("wood", "wood.png").glossy(0.25));
    let chair_material = gltf.material(MaterialSpec::plain("chair", [0.1, 0.22, 0.45]).glossy(0.4));
    let metal_material = gltf.material(MaterialSpec::plain("steel", [0.56, 0.57, 0.58]).metal(0.3));
    let books_material = gltf.material(MaterialSpec::textured("books", "books.png"));
    let frame_material = gltf.material(MaterialSpec::plain("window frame", [0.85, 0.85, 0.85]).glossy(0.5));

    // The shell: floor, ceiling, three solid walls; the back wall (+Z) has windows.
    let mut floor = Mesh::default();
    floor.cuboid(Vec3::new(-WALL, -WALL, -WALL), Vec3::new(WIDTH + WALL, 0.0, DEPTH + WALL), 1.0, false);
    let mut ceiling = Mesh::default();
    ceiling.cuboid(Vec3::new(-WALL, HEIGHT, -WALL), Vec3::new(WIDTH + WALL, HEIGHT + WALL, DEPTH + WALL), 1.0, false);
    let mut walls = Mesh::default();
    walls.cuboid(Vec3::new(-WALL, 0.0, -WALL), Vec3::new(WIDTH + WALL, HEIGHT, 0.0), 0.5, false);
    walls.cuboid(Vec3::new(-WALL, 0.0, 0.0), Vec3::new(0.0, HEIGHT, DEPTH), 0.5, false);
    walls.cuboid(Vec3::new(WIDTH, 0.0, 0.0), Vec3::new(WIDTH + WALL, HEIGHT, DEPTH), 0.5, false);
    // Back wall: a sill band, a lintel band, and piers between narrow windows.
    let mut frames = Mesh::default();
    let (sill, lintel) = (1.0, 2.5);
    walls.cuboid(Vec3::new(0.0, 0.0, DEPTH), Vec3::new(WIDTH, sill, DEPTH + WALL), 0.5, false);
    walls.cuboid(Vec3::new(0.0, lintel, DEPTH), Vec3::new(WIDTH, HEIGHT, DEPTH + WALL), 0.5, false);
    let windows = 8;
    let pitch = WIDTH / windows as f32;
    for i in 0..=windows {
        let x = i as f32 * pitch;
        let pier = if i == 0 || i == windows { 0.6 } else { 0.75 };
        let (x0, x1) = ((x - pier / 2.0).max(0.0), (x + pier / 2.0).min(WIDTH));
        walls.cuboid(Vec3::new(x0, sill, DEPTH), Vec3::new(x1, lintel, DEPTH + WALL), 0.5, false);
    }
    // Mullions: thin bars across each opening make the sunlit patches smaller still.
    for i in 0..windows {
        let centre = (i as f32 + 0.5) * pitch;
        for k in 1..4 {
            let y = sill + (lintel - sill) * k as f32 / 4.0;
            frames.cuboid(
                Vec3::new(centre - pitch / 2.0, y - 0.03, DEPTH + 0.05),
                Vec3::new(centre + pitch / 2.0, y + 0.03, DEPTH + 0.12),
                1.0,
                false,
            );
        }
        frames.cuboid(
            Vec3::new(centre - 0.03, sill, DEPTH + 0.05),
            Vec3::new(centre + 0.03, lintel, DEPTH + 0.12),
            1.0,
            false,
        );
    }

    // The board on the front wall and shelves of books on the left wall.
    let mut board = Mesh::default();
    board.cuboid(Vec3::new(2.0, 0.9, 0.0), Vec3::new(7.0, 2.3, 0.03), 0.2, false);
    let mut shelves = Mesh::default();
    let mut books = Mesh::default();
    for level in 0..4 {
        let y = 0.3 + level as f32 * 0.45;
        shelves.cuboid(Vec3::new(0.0, y, 1.5), Vec3::new(0.35, y + 0.03, 5.5), 1.0, false);
        books.cuboid(Vec3::new(0.02, y + 0.03, 1.6), Vec3::new(0.3, y + 0.3, 5.4), 0.25, false);
    }

    // One desk with its chair, instanced in rows facing the board.
    let mut desk_wood = Mesh::default();
    let mut desk_metal = Mesh::default();
    desk_wood.cuboid(Vec3::new(-0.6, 0.72, -0.3), Vec3::new(0.6, 0.76, 0.3), 1.0, false);
    for (x, z) in [(-0.55, -0.25), (0.55, -0.25), (-0.55, 0.25), (0.55, 0.25)] {
        desk_metal.cylinder(Vec3::new(x, 0.0, z), 0.02, 0.72, 10);
    }
    let mut chair = Mesh::default();
    chair.cuboid(Vec3::new(-0.22, 0.44, 0.45), Vec3::new(0.22, 0.47, 0.85), 1.0, false);
    chair.cuboid(Vec3::new(-0.22, 0.47, 0.83), Vec3::new(0.22, 0.9, 0.86), 1.0, false);
    for (x, z) in [(-0.2, 0.47), (0.2, 0.47), (-0.2, 0.83), (0.2, 0.83)] {
        desk_metal.cylinder(Vec3::new(x, 0.0, z), 0.015, 0.44, 8);
    }

    let shell = gltf.mesh(
        "shell",
        &[
            (&floor, floor_material),
            (&ceiling, ceiling_material),
            (&walls, wall_material),
            (&frames, frame_material),
            (&board, board_material),
            (&shelves, wood_material),
            (&books, books_material),
        ],
    );
    gltf.instance(shell, Mat4::IDENTITY);
    let desk = gltf.mesh(
        "desk and chair",
        &[(&desk_wood, wood_material), (&desk_metal, metal_material), (&chair, chair_material)],
    );
    for row in 0..4 {
        for column in 0..3 {
            let position = Vec3::new(2.0 + column as f32 * 2.5, 0.0, 2.2 + row as f32 * 1.2);
            gltf.instance(desk, Mat4::from_translation(position));
        }
    }
    let triangles = gltf.triangle_count();
    gltf.write(folder, "classroom")?;

    // A strong low sun from behind the room, sky seen through the windows.
    // The sun stands high behind the back wall, so its patches fall on the
    // floor and the last desks near that wall, which the camera never faces.
    write_environment(folder, [1.2, 1.4, 1.8], Some(([0.25, 1.0, 0.45], [480.0, 450.0, 400.0])))?;
    let keys = [
        (0, [1.2, 1.6, 4.8], [4.5, 1.1, 0.0]),
        (50, [3.0, 1.5, 4.6], [4.5, 1.2, 0.0]),
        (100, [5.0, 1.4, 4.4], [4.0, 1.0, 0.0]),
        (150, [7.2, 1.5, 4.2], [4.0, 1.1, 0.0]),
        (199, [7.9, 1.7, 3.4], [3.0, 0.9, 0.0]),
    ];
    write_camera(
        folder,
        "camera.toml",
        50.0,
        &keys.map(|(frame, position, look_at)| CameraKeyframe { frame, position, look_at }),
    )?;
    Ok(triangles)
}
