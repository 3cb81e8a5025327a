mod common;

use std::sync::Arc;

use common::{Pixel, hash01, write_dataset};
use dataset::batches::{BatchOrder, BatchShape, BatchStream, Features, TrainingPair, nonlinear, rotated_source};
use dataset::modulation::demodulate;
use dataset::{Dataset, Pair, TargetKind};

const SIZE: usize = 24;
const FRAMES: usize = 9;

fn input_pixel(t: usize, y: usize, x: usize) -> Pixel {
    Pixel {
        color: [0, 1, 2].map(|c| 4.0 * hash01(t, y * 100 + x, c, 1)),
        albedo: [0, 1, 2].map(|c| 0.1 + 0.8 * hash01(t, y * 100 + x, c, 2)),
        normal: [0, 1, 2].map(|c| 2.0 * hash01(t, y * 100 + x, c, 3) - 1.0),
    }
}

fn target_pixel(t: usize, y: usize, x: usize) -> Pixel {
    Pixel { color: [0, 1, 2].map(|c| 3.0 * hash01(t, y * 100 + x, c, 4)), ..input_pixel(t, y, x) }
}

fn pair(dir: &std::path::Path, kind: TargetKind) -> Arc<Vec<TrainingPair>> {
    write_dataset(&dir.join("input"), FRAMES, SIZE, SIZE, 1, input_pixel);
    write_dataset(&dir.join("target"), FRAMES, SIZE, SIZE, 2, target_pixel);
    let pair = Pair::new(Dataset::open(&dir.join("input")).unwrap(), Dataset::open(&dir.join("target")).unwrap(), kind)
        .unwrap();
    Arc::new(vec![TrainingPair { pair, kind }])
}

#[test]
fn quarter_turns_are_counter_clockwise() {
    // [[a, b], [c, d]] turned a quarter counter-clockwise is [[b, d], [a, c]].
    let source = |row, column| rotated_source(1, 2, row, column);
    assert_eq!([source(0, 0), source(0, 1), source(1, 0), source(1, 1)], [(0, 1), (1, 1), (0, 0), (1, 0)]);
    for (row, column) in [(0, 0), (1, 4), (6, 2)] {
        let mut at = (row, column);
        for _ in 0..4 {
            at = rotated_source(1, 7, at.0, at.1);
        }
        assert_eq!(at, (row, column), "four quarter turns are the identity");
        assert_eq!(rotated_source(2, 7, row, column), (6 - row, 6 - column));
    }
}

#[test]
fn a_rotated_batch_rotates_input_features_and_target_together() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = pair(dir.path(), TargetKind::Clean);
    let shape = BatchShape { crop: 8, frames: 3, size: 4, order: BatchOrder::Independent };
    let mut stream = BatchStream::new(pairs, shape.clone(), Features::ColorNormalAlbedo, 7).unwrap();
    let n = shape.crop;
    let eps = dataset::modulation::DEFAULT_EPSILON;
    let mut turns_seen = [false; 4];
    let mut gains_seen = Vec::new();
    for _ in 0..6 {
        let batch = stream.next_batch().unwrap();
        assert_eq!(batch.channels, 9);
        for (item, origin) in batch.origins.iter().enumerate() {
            let k = origin.augmentation.quarter_turns;
            turns_seen[k as usize] = true;
            gains_seen.push(origin.augmentation.gain);
            for t in 0..shape.frames {
                let input = batch.input_frame(t);
                let target = batch.target_frame(t);
                for y in 0..n {
                    for x in 0..n {
                        let (sy, sx) = rotated_source(k, n, y, x);
                        let (frame, row, column) = (origin.frames.start + t, origin.row + sy, origin.column + sx);
                        let (p, q) = (input_pixel(frame, row, column), target_pixel(frame, row, column));
                        for c in 0..3 {
                            let gain = origin.augmentation.gain[c];
                            let at = |ch: usize, channels: usize| ((item * channels + ch) * n + y) * n + x;
                            assert_eq!(input[at(c, 9)], nonlinear(gain * demodulate(p.color[c], p.albedo[c], eps)));
                            assert_eq!(input[at(3 + c, 9)], p.normal[c]);
                            assert_eq!(input[at(6 + c, 9)], p.albedo[c]);
                            assert_eq!(target[at(c, 3)], gain * demodulate(q.color[c], q.albedo[c], eps));
                        }
                    }
                }
            }
        }
    }
    assert_eq!(turns_seen, [true; 4], "every rotation occurs");
    assert!(gains_seen.iter().flatten().all(|g| (0.0..=2.0).contains(g)));
    assert!(gains_seen.iter().flatten().any(|&g| (g - 1.0).abs() > 0.1), "clean targets get gains");
}

#[test]
fn noisy_targets_get_no_gain() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = pair(dir.path(), TargetKind::Noisy);
    let mut stream = BatchStream::new(
        pairs,
        BatchShape { crop: 8, frames: 3, size: 4, order: BatchOrder::Independent },
        Features::ColorNormal,
        3,
    )
    .unwrap();
    for _ in 0..5 {
        let batch = stream.next_batch().unwrap();
        assert!(batch.origins.iter().all(|o| o.augmentation.gain == [1.0; 3]));
    }
}

#[test]
fn consecutive_batches_continue_the_same_crops_until_the_sequence_ends() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = pair(dir.path(), TargetKind::Clean);
    let shape = BatchShape { crop: 8, frames: 2, size: 3, order: BatchOrder::Sequential };
    let mut stream = BatchStream::new(pairs, shape, Features::ColorNormal, 11).unwrap();
    let mut previous = stream.next_batch().unwrap().origins;
    let mut continued = 0;
    for _ in 0..30 {
        let batch = stream.next_batch().unwrap();
        let origins = batch.origins;
        let end = previous[0].frames.end;
        assert_eq!(batch.continues, end + 2 <= FRAMES);
        if end + 2 <= FRAMES {
            continued += 1;
            for (a, b) in previous.iter().zip(&origins) {
                assert_eq!(b.frames, end..end + 2);
                assert_eq!((b.row, b.column, b.augmentation), (a.row, a.column, a.augmentation));
            }
        }
        previous = origins;
    }
    assert!(continued > 5);
}

#[test]
fn the_same_seed_gives_the_same_batches() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = pair(dir.path(), TargetKind::Clean);
    let shape = BatchShape { crop: 8, frames: 2, size: 2, order: BatchOrder::Independent };
    let mut a = BatchStream::new(pairs.clone(), shape.clone(), Features::ColorNormal, 5).unwrap();
    let mut b = BatchStream::new(pairs.clone(), shape.clone(), Features::ColorNormal, 5).unwrap();
    let mut c = BatchStream::new(pairs, shape, Features::ColorNormal, 6).unwrap();
    let (x, y, z) = (a.next_batch().unwrap(), b.next_batch().unwrap(), c.next_batch().unwrap());
    assert_eq!(x.input, y.input);
    assert_ne!(x.input, z.input);
}

#[test]
fn pairs_smaller_than_a_crop_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = pair(dir.path(), TargetKind::Clean);
    let err = BatchStream::new(
        pairs,
        BatchShape { crop: 32, frames: 2, size: 1, order: BatchOrder::Independent },
        Features::ColorNormal,
        1,
    )
    .err()
    .expect("24x24 frames cannot give 32x32 crops")
    .to_string();
    assert!(err.contains("too small for 32x32 crops"), "{err}");
}

#[test]
fn independent_batches_draw_every_start_frame_about_equally_often() {
    let dir = tempfile::tempdir().unwrap();
    let pairs = pair(dir.path(), TargetKind::Noisy);
    let shape = BatchShape { crop: 8, frames: 3, size: 4, order: BatchOrder::Independent };
    let mut stream = BatchStream::new(pairs, shape, Features::ColorNormal, 21).unwrap();
    let starts = FRAMES - 3 + 1;
    let mut counts = vec![0usize; starts];
    let batches = 600;
    for _ in 0..batches {
        let batch = stream.next_batch().unwrap();
        assert!(!batch.continues);
        for origin in &batch.origins {
            counts[origin.frames.start] += 1;
        }
    }
    // 2400 crops over 7 start frames: about 343 each, standard deviation 17.
    let expected = (batches * 4) as f64 / starts as f64;
    for (start, &count) in counts.iter().enumerate() {
        assert!((count as f64 - expected).abs() < 5.0 * expected.sqrt(), "start {start}: {count} of {expected}");
    }
}
