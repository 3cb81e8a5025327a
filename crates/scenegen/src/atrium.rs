//! A Sponza-like atrium: a two-storey arcade of columns and arches around an
//! open court, galleries under a roof, banners of cloth hanging in the court,
//! sun and sky from above. Moderate dynamic range.

use std::path::Path;

use anyhow::Result;
use glam::{Mat4, Quat, Vec3};

use crate::gltf_writer::{GltfWriter, MaterialSpec};
use crate::mesh::Mesh;
use crate::{CameraKeyframe, textures, write_camera, write_environment};

/// The court is [0, COURT_X] x [0, COURT_Z]; galleries of depth GALLERY run round it.
const COURT_X: f32 = 10.0;
const COURT_Z: f32 = 24.0;
const GALLERY: f32 = 3.5;
const STOREY: f32 = 5.0;
const BAY: f32 = 4.0;

/// One bay of arcade, facing -X: a fluted column and the arch springing from
/// it, in stone, and the balustrade above, in metal.
fn bay(column_radius: f32) -> (Mesh, Mesh) {
    let mut mesh = Mesh::default();
    mesh.cuboid(Vec3::new(-0.45, 0.0, -0.45), Vec3::new(0.45, 0.35, 0.45), 1.0, false);
    mesh.cylinder(Vec3::new(0.0, 0.35, 0.0), column_radius, 3.2, 48);
    mesh.cuboid(Vec3::new(-0.4, 3.55, -0.4), Vec3::new(0.4, 3.8, 0.4), 1.0, false);
    // The arch over the opening to the next column, as a ring of voussoirs.
    let span = BAY / 2.0;
    let segments = 24;
    for i in 0..segments {
        let (a0, a1) = (
            std::f32::consts::PI * i as f32 / segments as f32,
            std::f32::consts::PI * (i + 1) as f32 / segments as f32,
        );
        let point = |a: f32, r: f32| Vec3::new(0.0, 3.8 + a.sin() * r, span - a.cos() * r);
        let (inner, outer) = (span - 0.35, span + 0.05);
        let (p0, p1, p2, p3) = (point(a0, inner), point(a1, inner), point(a1, outer), point(a0, outer));
        let depth = Vec3::X * 0.35;
        // Intrados (the underside) and the two faces of the arch.
        mesh.quad([p0 - depth, p0 + depth, p1 + depth, p1 - depth], 1.0);
        mesh.quad([p0 + depth, p3 + depth, p2 + depth, p1 + depth], 1.0);
        mesh.quad([p1 - depth, p2 - depth, p3 - depth, p0 - depth], 1.0);
    }
    // The wall above the arch up to the next floor.
    mesh.cuboid(Vec3::new(-0.35, 3.8 + span + 0.05, -0.4), Vec3::new(0.35, STOREY, BAY - 0.4), 0.5, false);
    // A balustrade of turned balusters along the bay, on the upper storey only it shows.
    let mut balustrade = Mesh::default();
    for i in 0..12 {
        let z = 0.3 + i as f32 * (BAY - 0.6) / 11.0;
        balustrade.cylinder(Vec3::new(0.0, STOREY, z), 0.06, 0.9, 16);
    }
    balustrade.cuboid(Vec3::new(-0.12, STOREY + 0.9, 0.0), Vec3::new(0.12, STOREY + 1.0, BAY), 1.0, false);
    (mesh, balustrade)
}

/// A banner hanging from (0, top, 0) in the XY plane, folded by a sine wave.
fn banner(width: f32, length: f32, folds: f32) -> Mesh {
    let (columns, rows) = (40u32, 80u32);
    let mut mesh = Mesh::default();
    for j in 0..=rows {
        for i in 0..=columns {
            let (u, v) = (i as f32 / columns as f32, j as f32 / rows as f32);
            let x = (u - 0.5) * width;
            let fold = (u * folds * std::f32::consts::TAU).sin() * 0.08 * (0.3 + v);
            mesh.positions.push(Vec3::new(x, -v * length, fold));
            let slope =
                (u * folds * std::f32::consts::TAU).cos() * 0.08 * (0.3 + v) * folds * std::f32::consts::TAU / width;
            mesh.normals.push(Vec3::new(-slope, 0.0, 1.0).normalize());
            mesh.uvs.push(glam::Vec2::new(u, v * length / width));
        }
    }
    for j in 0..rows {
        for i in 0..columns {
            let a = j * (columns + 1) + i;
            let b = a + columns + 1;
            mesh.indices.extend([a, b + 1, a + 1, a, b, b + 1]);
        }
    }
    mesh
}

pub fn generate(folder: &Path) -> Result<usize> {
    textures::plaster(&folder.join("stone.png"), [0.62, 0.55, 0.45], 11)?;
    textures::tiles(&folder.join("paving.png"), [0.5, 0.45, 0.38], [0.42, 0.38, 0.33], 2, 12)?;
    textures::fabric(&folder.join("cloth-red.png"), [0.55, 0.06, 0.05], 13)?;
    textures::fabric(&folder.join("cloth-green.png"), [0.08, 0.35, 0.1], 14)?;
    textures::fabric(&folder.join("cloth-blue.png"), [0.07, 0.12, 0.45], 15)?;

    let mut gltf = GltfWriter::default();
    let stone = gltf.material(MaterialSpec::textured("stone", "stone.png"));
    let paving = gltf.material(MaterialSpec::textured("paving", "paving.png").glossy(0.3));
    let bronze = gltf.material(MaterialSpec::plain("bronze", [0.71, 0.5, 0.3]).metal(0.3));
    let cloths = ["cloth-red.png", "cloth-green.png", "cloth-blue.png"]
        .map(|file| gltf.material(MaterialSpec::textured(file, file)));

    // Floor, outer walls and the gallery roofs; the court is open to the sky.
    let (x0, x1, z0, z1) = (-GALLERY, COURT_X + GALLERY, -GALLERY, COURT_Z + GALLERY);
    let mut floor = Mesh::default();
    floor.cuboid(Vec3::new(x0 - 0.3, -0.3, z0 - 0.3), Vec3::new(x1 + 0.3, 0.0, z1 + 0.3), 0.5, false);
    let mut shell = Mesh::default();
    let top = 2.0 * STOREY + 1.0;
    shell.cuboid(Vec3::new(x0 - 0.3, 0.0, z0 - 0.3), Vec3::new(x0, top, z1 + 0.3), 0.25, false);
    shell.cuboid(Vec3::new(x1, 0.0, z0 - 0.3), Vec3::new(x1 + 0.3, top, z1 + 0.3), 0.25, false);
    shell.cuboid(Vec3::new(x0, 0.0, z0 - 0.3), Vec3::new(x1, top, z0), 0.25, false);
    shell.cuboid(Vec3::new(x0, 0.0, z1), Vec3::new(x1, top, z1 + 0.3), 0.25, false);
    for storey in 1..=2 {
        let y = storey as f32 * STOREY;
        // Gallery floors (and the roof), a ring around the court opening.
        for (min, max) in [
            (Vec3::new(x0, y - 0.25, z0), Vec3::new(0.0, y, z1)),
            (Vec3::new(COURT_X, y - 0.25, z0), Vec3::new(x1, y, z1)),
            (Vec3::new(0.0, y - 0.25, z0), Vec3::new(COURT_X, y, 0.0)),
            (Vec3::new(0.0, y - 0.25, COURT_Z), Vec3::new(COURT_X, y, z1)),
        ] {
            shell.cuboid(min, max, 0.25, false);
        }
    }
    let roof = 2.0 * STOREY + 1.0;
    for (min, max) in [
        (Vec3::new(x0, roof, z0), Vec3::new(0.0, roof + 0.3, z1)),
        (Vec3::new(COURT_X, roof, z0), Vec3::new(x1, roof + 0.3, z1)),
        (Vec3::new(0.0, roof, z0), Vec3::new(COURT_X, roof + 0.3, 0.0)),
        (Vec3::new(0.0, roof, COURT_Z), Vec3::new(COURT_X, roof + 0.3, z1)),
    ] {
        shell.cuboid(min, max, 0.25, false);
    }
    let structure = gltf.mesh("structure", &[(&floor, paving), (&shell, stone)]);
    gltf.instance(structure, Mat4::IDENTITY);

    // The arcades on the two long sides, both storeys, facing the court; the
    // last column of each row closes it without an arch past the court.
    let ((lower_stone, lower_metal), (upper_stone, upper_metal)) = (bay(0.32), bay(0.24));
    let lower = gltf.mesh("lower bay", &[(&lower_stone, stone), (&lower_metal, bronze)]);
    let upper = gltf.mesh("upper bay", &[(&upper_stone, stone), (&upper_metal, bronze)]);
    let mut column = Mesh::default();
    column.cylinder(Vec3::ZERO, 0.32, 3.8, 48);
    let last_column = gltf.mesh("last column", &[(&column, stone)]);
    let bays = (COURT_Z / BAY) as u32;
    for (side_x, rotation, offset) in
        [(0.0f32, Quat::IDENTITY, 0.0), (COURT_X, Quat::from_rotation_y(std::f32::consts::PI), BAY)]
    {
        for storey in 0..2 {
            let y = storey as f32 * STOREY;
            for i in 0..bays {
                let mesh = if storey == 0 { lower } else { upper };
                let translation = Vec3::new(side_x, y, i as f32 * BAY + offset);
                gltf.instance(mesh, Mat4::from_rotation_translation(rotation, translation));
            }
            gltf.instance(last_column, Mat4::from_translation(Vec3::new(side_x, y, bays as f32 * BAY)));
        }
    }

    // Banners hanging from the upper galleries into the court.
    let banner_mesh = banner(1.6, 6.5, 3.0);
    let banners: Vec<usize> = cloths.iter().map(|&material| gltf.mesh("banner", &[(&banner_mesh, material)])).collect();
    for i in 0..6 {
        let z = 2.0 + i as f32 * 4.0;
        for (x, turn) in [(0.9f32, std::f32::consts::FRAC_PI_2), (COURT_X - 0.9, -std::f32::consts::FRAC_PI_2)] {
            let transform =
                Mat4::from_rotation_translation(Quat::from_rotation_y(turn), Vec3::new(x, 2.0 * STOREY - 0.2, z));
            gltf.instance(banners[(i + (x > 5.0) as usize) % 3], transform);
        }
    }
    let triangles = gltf.triangle_count();
    gltf.write(folder, "atrium")?;

    write_environment(folder, [0.9, 1.0, 1.2], Some(([0.35, 1.0, 0.2], [7.0, 6.6, 6.0])))?;
    let keys = [
        (0, [-1.8, 1.7, -1.0], [5.0, 3.0, 12.0]),
        (50, [2.5, 1.6, 4.0], [6.0, 4.0, 14.0]),
        (100, [5.0, 1.7, 10.0], [9.0, 5.0, 18.0]),
        (150, [8.0, 1.6, 16.0], [2.0, 4.0, 22.0]),
        (199, [11.5, 1.7, 20.0], [4.0, 3.0, 8.0]),
    ];
    write_camera(
        folder,
        "camera.toml",
        55.0,
        &keys.map(|(frame, position, look_at)| CameraKeyframe { frame, position, look_at }),
    )?;
    Ok(triangles)
}
