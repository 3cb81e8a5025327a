//! A training configuration (`sppkit train --config FILE.toml`), parsed and
//! validated.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    let _ = denoise::TrainConfig::parse(text);
});
