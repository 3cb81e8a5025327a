//! The committed scenes are exactly what the generator writes, and have the
//! size and camera paths the study's roles need.

use std::path::Path;

fn repo_scenes() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes")
}

#[test]
fn committed_scenes_match_the_generator_byte_for_byte() {
    let dir = tempfile::tempdir().unwrap();
    scenegen::generate_all(dir.path()).unwrap();
    for (name, _) in scenegen::SCENES {
        let generated = dir.path().join(name);
        for entry in std::fs::read_dir(&generated).unwrap() {
            let file = entry.unwrap().file_name();
            let committed = std::fs::read(repo_scenes().join(name).join(&file)).unwrap_or_else(|_| {
                panic!("scenes/{name}/{} is not committed; run `make scenes`", file.to_string_lossy())
            });
            assert!(
                committed == std::fs::read(generated.join(&file)).unwrap(),
                "scenes/{name}/{} is stale; run `make scenes`",
                file.to_string_lossy()
            );
        }
    }
}

#[test]
fn shipped_scenes_load_with_their_sizes_lights_and_camera_paths() {
    let folder_size = |name: &str| -> u64 {
        std::fs::read_dir(repo_scenes().join(name)).unwrap().map(|e| e.unwrap().metadata().unwrap().len()).sum()
    };
    for (name, minimum_triangles) in [("classroom", 1_000), ("atrium", 100_000), ("courtyard", 500_000)] {
        let scene = scene::Scene::load(&repo_scenes().join(name)).unwrap();
        assert!(scene.warnings.is_empty(), "{name}: {:?}", scene.warnings);
        assert!(scene.triangles.len() >= minimum_triangles, "{name}: {} triangles", scene.triangles.len());
        assert!(scene.environment.sky.is_some() && scene.environment.sun.is_some(), "{name} is lit by sky and sun");
        assert!(!scene.textures.is_empty(), "{name} has albedo textures");
        assert!(folder_size(name) < 20_000_000, "{name}: {} bytes", folder_size(name));
        let camera = scene.camera.clone().expect("a camera path");
        assert!(
            camera.keys().last().unwrap().frame >= 199,
            "{name}: camera path of {} frames",
            camera.keys().last().unwrap().frame + 1
        );
        // It renders: a lit, finite frame.
        let renderer = render::Renderer::new(&scene);
        let settings = render::RenderSettings {
            width: 16,
            height: 16,
            spp: 2,
            seed: 1,
            max_bounces: 1,
            aovs_only: false,
            materials: Default::default(),
            masking: Default::default(),
        };
        let view = render::camera::Camera::new(camera.at(0), 16, 16);
        let rendered = renderer.render_frame(&view, 0, &settings, &std::sync::atomic::AtomicU64::new(0));
        let mean = rendered.frame.color.iter().flatten().sum::<f32>() / (16 * 16 * 3) as f32;
        assert!(rendered.nonfinite_samples == 0 && mean > 0.0, "{name}: mean {mean}");
    }
    let courtyard = scene::Scene::load(&repo_scenes().join("courtyard")).unwrap();
    assert!(courtyard.materials.iter().any(|m| m.is_cut_out()), "alpha-masked leaves");
    assert!(courtyard.camera.unwrap().keys().last().unwrap().frame >= 999, "a 1000-frame training path");
    let validation = scene::CameraPath::load(&repo_scenes().join("courtyard/camera-validation.toml")).unwrap();
    assert!(validation.keys().last().unwrap().frame >= 99, "a 100-frame validation path");
}
