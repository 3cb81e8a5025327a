//! scene.toml (sky and sun) parsing.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|text: &str| {
    let _ = scene::environment::Environment::parse(text);
});
