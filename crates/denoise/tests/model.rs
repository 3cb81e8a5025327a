mod common;

use burn::tensor::{Device, Tensor, TensorData};
use denoise::NetworkConfig;

fn tiny() -> NetworkConfig {
    NetworkConfig { encoder_widths: vec![4, 6], bottleneck_width: 8, ..NetworkConfig::default() }
}

fn frame(seed: u64, size: usize, device: &Device) -> Tensor<4> {
    let values = (0..6 * size * size).map(|i| common::hash01(i, 0, 0, seed)).collect::<Vec<_>>();
    Tensor::from_data(TensorData::new(values, [1, 6, size, size]), device)
}

fn values(t: &Tensor<4>) -> Vec<f32> {
    t.to_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn the_study_network_maps_six_channels_to_rgb_at_full_resolution() {
    let device = Device::flex();
    let config = NetworkConfig::default();
    assert_eq!(config.encoder_widths, [32, 43, 57, 76, 101]);
    assert_eq!(config.size_multiple(), 32);
    let network = config.init(1, &device);
    let (output, hidden) = network.forward_frame(frame(1, 64, &device), None);
    assert_eq!(output.dims(), [1, 3, 64, 64]);
    // The recurrent state is channels-last, as the activations are.
    let shapes: Vec<_> = hidden.iter().map(|h| h.dims()).collect();
    assert_eq!(shapes, [[1, 64, 64, 32], [1, 32, 32, 43], [1, 16, 16, 57], [1, 8, 8, 76], [1, 4, 4, 101]]);
}

#[test]
fn the_recurrence_is_live_and_causal() {
    let device = Device::flex();
    let network = tiny().init(3, &device);
    let (a, a2, b) = (frame(1, 16, &device), frame(2, 16, &device), frame(3, 16, &device));
    let first = network.forward_sequence(vec![a.clone(), b.clone()], None).0;
    let changed_past = network.forward_sequence(vec![a2.clone(), b.clone()], None).0;
    let changed_future = network.forward_sequence(vec![a.clone(), a2], None).0;
    assert_ne!(values(&first[1]), values(&changed_past[1]), "frame t depends on frame t-1");
    assert_eq!(values(&first[0]), values(&changed_future[0]), "frame t does not depend on frame t+1");
    let (alone, _) = network.forward_frame(a, None);
    assert_eq!(values(&first[0]), values(&alone), "a sequence's first frame starts from a zero state");
}

#[test]
fn initialisation_is_seeded_and_he_scaled() {
    let device = Device::flex();
    let input = frame(9, 16, &device);
    let out = |seed| values(&tiny().init(seed, &device).forward_frame(input.clone(), None).0);
    assert_eq!(out(5), out(5));
    assert_ne!(out(5), out(6));
    // He initialisation keeps activations of a deep stack from vanishing or exploding.
    let deep = NetworkConfig::default().init(1, &device);
    let (output, hidden) = deep.forward_frame(frame(4, 64, &device), None);
    let rms = |t: &Tensor<4>| {
        let v = values(t);
        (v.iter().map(|x| x * x).sum::<f32>() / v.len() as f32).sqrt()
    };
    for level in &hidden {
        let r = rms(level);
        assert!((0.05..20.0).contains(&r), "activation rms {r} at {:?}", level.dims());
    }
    assert!(rms(&output) > 0.01);
}
