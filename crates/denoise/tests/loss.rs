use burn::tensor::{Device, Tensor, TensorData};
use denoise::Loss;
use denoise::loss::HDR_EPSILON;

fn tensor(values: &[f32], device: &Device) -> Tensor<4> {
    Tensor::from_data(TensorData::new(values.to_vec(), [1, 3, 1, values.len() / 3]), device)
}

#[test]
fn hdr_loss_gradient_stops_at_the_denominator() {
    let device = Device::flex().autodiff();
    let x = [0.0f32, 0.5, 2.0, 10.0, 0.02, 3.0];
    let y = [0.1f32, 0.4, 1.0, 12.0, 0.0, 3.0];
    let xt = tensor(&x, &device).require_grad();
    let loss = Loss::Hdr.sequence(std::slice::from_ref(&xt), &[tensor(&y, &device)]);
    let n = x.len() as f32;
    let value: f32 = loss.clone().into_scalar();
    let expected: f32 = x.iter().zip(&y).map(|(x, y)| (x - y).powi(2) / (x + HDR_EPSILON).powi(2)).sum::<f32>() / n;
    assert!((value - expected).abs() <= 1e-5 * expected, "{value} vs {expected}");
    let gradient: Vec<f32> = xt.grad(&loss.backward()).unwrap().to_data().try_to_vec::<f32>().unwrap();
    for ((g, x), y) in gradient.iter().zip(&x).zip(&y) {
        let analytic = 2.0 * (x - y) / (x + HDR_EPSILON).powi(2) / n;
        // The derivative through the denominator would add -2(x-y)^2/(x+0.01)^3.
        assert!((g - analytic).abs() <= 1e-4 * analytic.abs().max(1e-3), "x {x} y {y}: {g} vs {analytic}");
    }
}

#[test]
fn hdr_readings_differ_only_below_zero() {
    let device = Device::flex();
    let x = [-0.5f32, -3.0, -0.2, 0.0, 0.5, 2.0];
    let y = [0.0f32, 1.0, 2.0, 0.0, 0.1, 2.5];
    let value = |loss: Loss| -> f32 { loss.sequence(&[tensor(&x, &device)], &[tensor(&y, &device)]).into_scalar() };
    let expected = |base: fn(f32) -> f32| -> f32 {
        x.iter().zip(&y).map(|(x, y)| (x - y).powi(2) / (base(*x) + HDR_EPSILON).powi(2)).sum::<f32>() / 6.0
    };
    for (loss, formula) in [
        (Loss::Hdr, expected(f32::abs)),
        (Loss::HdrClamped, expected(|x| x.max(0.0))),
        (Loss::HdrLiteral, expected(|x| x)),
    ] {
        let got = value(loss);
        assert!(got.is_finite() && (got - formula).abs() <= 1e-5 * formula, "{loss:?}: {got} vs {formula}");
    }
    // The clamped reading divides every negative output by 1e-4; |x| does not.
    assert!(value(Loss::HdrClamped) > 1000.0 * value(Loss::Hdr));
}

#[test]
fn l1_l2_and_nonlinear_l1_by_hand() {
    let device = Device::flex();
    let (x, y) = ([1.0f32, 2.0, 4.0], [0.0f32, 4.0, 1.0]);
    let scalar = |loss: Loss| -> f32 { loss.sequence(&[tensor(&x, &device)], &[tensor(&y, &device)]).into_scalar() };
    assert!((scalar(Loss::L1) - 2.0).abs() < 1e-6);
    assert!((scalar(Loss::L2) - 14.0 / 3.0).abs() < 1e-5);
    let nonlinear = (1.0 + (2.0 - 4f32.powf(0.2)).abs() + (4.0f32 - 1.0).abs()) / 3.0;
    assert!((scalar(Loss::L1Nonlinear) - nonlinear).abs() < 1e-5);
}

#[test]
fn chaitanya_loss_is_zero_only_for_a_perfect_output_and_sees_temporal_change() {
    let device = Device::flex();
    let frame = |v: f32| Tensor::<4>::full([1, 3, 8, 8], v, &device);
    let targets = vec![frame(1.0), frame(2.0), frame(3.0)];
    let perfect: f32 = Loss::Chaitanya.sequence(&targets, &targets).into_scalar();
    assert!(perfect.abs() < 1e-7);
    // Outputs with the right frame differences but an offset lose only the spatial term.
    let shifted: Vec<_> = targets.iter().map(|t| t.clone().add_scalar(0.5)).collect();
    let offset: f32 = Loss::Chaitanya.sequence(&shifted, &targets).into_scalar();
    assert!((offset - 0.8 * 0.5).abs() < 1e-5, "{offset}");
    // A constant output sequence misses the temporal change as well.
    let constant = vec![frame(2.0), frame(2.0), frame(2.0)];
    let flat: f32 = Loss::Chaitanya.sequence(&constant, &targets).into_scalar();
    assert!(flat > 0.0);
}
