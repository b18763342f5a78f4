//! Fuzzes `RunConfig::from_toml` on arbitrary UTF-8, alone and spliced into the default config's TOML.
#![no_main]

use arbitrary::Arbitrary;
use cocrit_protocol::config::RunConfig;
use libfuzzer_sys::fuzz_target;
use std::sync::LazyLock;

#[derive(Debug, Arbitrary)]
struct Input<'a> {
    /// Where to splice `text` into the default config's TOML; None: `text` alone.
    splice_at: Option<u16>,
    /// How many bytes of the default TOML `text` replaces there.
    replace: u8,
    text: &'a str,
}

static DEFAULT_TOML: LazyLock<String> = LazyLock::new(|| RunConfig::default().to_toml());

fn floor_char_boundary(s: &str, mut at: usize) -> usize {
    at = at.min(s.len());
    while !s.is_char_boundary(at) {
        at -= 1;
    }
    at
}

fuzz_target!(|input: Input| {
    let text = match input.splice_at {
        None => input.text.to_string(),
        Some(at) => {
            let base = &*DEFAULT_TOML;
            let start = floor_char_boundary(base, at as usize % (base.len() + 1));
            let end = floor_char_boundary(base, start + input.replace as usize);
            format!("{}{}{}", &base[..start], input.text, &base[end..])
        }
    };
    match RunConfig::from_toml(&text, "fuzz.toml") {
        Ok(config) => {
            if let Err(e) = config.validate() {
                drop(e.to_string());
            }
            // A parsed config is written to the run dir's config.toml and read back on resume.
            let written = config.to_toml();
            let back = RunConfig::from_toml(&written, "config.toml").expect("a written config parses");
            assert_eq!(back.to_toml(), written, "a config survives its round trip");
        }
        Err(e) => drop(e.to_string()),
    }
});
