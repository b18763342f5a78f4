//! The book's configuration reference (`docs/src/reference/configuration.md`) is generated from
//! the config structs' doc comments and from `RunConfig::default()`; this test fails when the
//! committed page differs from what the sources give now.
//!
//! Regenerate the page: `COCRIT_BLESS=1 cargo test --release -p cocrit-tests --test config_reference`.

use cocrit_protocol::RunConfig;
use quote::ToTokens;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// One section of a config file and the struct that declares it.
struct Section {
    /// The TOML table's name (`[run]`).
    name: &'static str,
    /// The source file declaring the struct, relative to the workspace root.
    file: &'static str,
    /// The struct's name.
    ty: &'static str,
}

/// Every section the reference documents, in the page's order. When a section's struct moves to
/// another file, only this list changes.
const SECTIONS: &[Section] = &[
    Section { name: "run", file: "protocol/src/config.rs", ty: "RunSection" },
    Section { name: "learner", file: "protocol/src/config.rs", ty: "LearnerSection" },
    Section { name: "actor", file: "protocol/src/config.rs", ty: "ActorSection" },
    Section { name: "ddpg", file: "learner/src/algorithms/ddpg/config.rs", ty: "DdpgConfig" },
    Section { name: "td3", file: "learner/src/algorithms/td3/config.rs", ty: "Td3Config" },
    Section { name: "sac", file: "learner/src/algorithms/sac/config.rs", ty: "SacConfig" },
    Section { name: "d4pg", file: "learner/src/algorithms/d4pg/config.rs", ty: "D4pgConfig" },
    Section { name: "a2c", file: "learner/src/algorithms/a2c/config.rs", ty: "A2cConfig" },
    Section { name: "ppo", file: "learner/src/algorithms/ppo/config.rs", ty: "PpoConfig" },
    Section { name: "acting", file: "protocol/src/config.rs", ty: "ActingSection" },
    Section { name: "gym", file: "protocol/src/config.rs", ty: "GymSection" },
];

/// Where the generated page lives, relative to the workspace root.
const PAGE: &str = "docs/src/reference/configuration.md";

const REGENERATE: &str = "COCRIT_BLESS=1 cargo test --release -p cocrit-tests --test config_reference";

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("the tests crate sits in the workspace root").to_path_buf()
}

/// The text of `///` comments among `attrs`, one string per comment line, the leading space cut.
fn doc_lines(attrs: &[syn::Attribute]) -> Vec<String> {
    attrs
        .iter()
        .filter(|a| a.path().is_ident("doc"))
        .filter_map(|a| match &a.meta {
            syn::Meta::NameValue(syn::MetaNameValue { value: syn::Expr::Lit(syn::ExprLit { lit: syn::Lit::Str(s), .. }), .. }) => Some(s.value()),
            _ => None,
        })
        .map(|line| line.strip_prefix(' ').unwrap_or(&line).trim_end().to_string())
        .collect()
}

/// A doc comment as one paragraph (its lines joined by spaces).
fn paragraph(attrs: &[syn::Attribute]) -> String {
    doc_lines(attrs).join(" ").trim().to_string()
}

/// Text that is safe inside one markdown table cell.
fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

/// Whether `attrs` hold `#[serde(...)]` mentioning `word` (e.g. `untagged`).
fn has_serde_word(attrs: &[syn::Attribute], word: &str) -> bool {
    attrs.iter().filter(|a| a.path().is_ident("serde")).any(|a| a.meta.to_token_stream().to_string().contains(word))
}

/// `DdpgCos` as serde's `rename_all = "kebab-case"` writes it: `ddpg-cos`.
fn kebab_case(ident: &str) -> String {
    let mut out = String::new();
    for (i, c) in ident.chars().enumerate() {
        if c.is_uppercase() && i > 0 {
            out.push('-');
        }
        out.extend(c.to_lowercase());
    }
    out
}

/// The parsed source files the sections name.
struct Sources {
    files: Vec<(String, syn::File)>,
}

impl Sources {
    fn read(root: &Path) -> Self {
        let names: BTreeSet<&str> = SECTIONS.iter().map(|s| s.file).collect();
        let files = names
            .into_iter()
            .map(|name| {
                let text = std::fs::read_to_string(root.join(name)).unwrap_or_else(|e| panic!("reading {name}: {e}"));
                let file = syn::parse_file(&text).unwrap_or_else(|e| panic!("parsing {name}: {e}"));
                (name.to_string(), file)
            })
            .collect();
        Self { files }
    }

    fn items(&self) -> impl Iterator<Item = &syn::Item> {
        self.files.iter().flat_map(|(_, f)| f.items.iter())
    }

    fn find_struct(&self, section: &Section) -> &syn::ItemStruct {
        let (_, file) = self.files.iter().find(|(name, _)| name == section.file).expect("every section's file was read");
        file.items
            .iter()
            .find_map(|item| match item {
                syn::Item::Struct(s) if s.ident == section.ty => Some(s),
                _ => None,
            })
            .unwrap_or_else(|| panic!("`struct {}` (section [{}]) is not declared in {}: update SECTIONS in {}", section.ty, section.name, section.file, file!()))
    }

    /// The serde enums (a kebab-case `Deserialize`) of the read files, by name.
    fn find_enum(&self, name: &str) -> Option<&syn::ItemEnum> {
        self.items().find_map(|item| match item {
            syn::Item::Enum(e) if e.ident == name && has_serde_word(&e.attrs, "kebab-case") => Some(e),
            _ => None,
        })
    }
}

/// A field's type as written in the source, without spaces: `Option<String>`.
fn type_name(ty: &syn::Type) -> String {
    ty.to_token_stream().to_string().replace(' ', "")
}

/// The reference page, from the sources and the defaults.
fn render(sources: &Sources, defaults: &toml::Table) -> String {
    let mut out = String::new();
    out.push_str("# Configuration reference\n\n");
    out.push_str(&format!(
        "<!-- Generated by tests/tests/config_reference.rs from the config structs' doc comments and RunConfig::default(); do not edit by hand. Regenerate: {REGENERATE} -->\n\n"
    ));
    out.push_str(
        "A config file (`deploy/launch.sh --config FILE`, and every run dir's `config.toml`) is TOML with the sections below. \
Besides `[run]`, `[learner]` and `[actor]`, a config holds the section of its algorithm only (`[ddpg]` for ddpg, ddpg-c, ddpg-os and ddpg-cos; \
each algorithm declares and checks its own, in `learner/src/algorithms/<algo>/config.rs`). \
Every field is optional: a missing one takes the default shown here (`RunConfig::default()` and each algorithm's defaults, serialized as a config file writes them). \
Command-line flags override the file. Unknown fields, wrong types and out-of-range values are refused with the field named and the allowed values.\n",
    );
    let mut enums_used: Vec<String> = Vec::new();
    for section in SECTIONS {
        let item = sources.find_struct(section);
        let section_defaults = defaults.get(section.name).and_then(|v| v.as_table());
        out.push_str(&format!("\n## `[{}]`\n\n", section.name));
        out.push_str(&format!("{}\n\n", paragraph(&item.attrs)));
        if section_defaults.is_none() {
            out.push_str("Not in the default config: present only when written (no field has a default but those marked optional).\n\n");
        }
        out.push_str("| field | type | default | meaning |\n|---|---|---|---|\n");
        let syn::Fields::Named(fields) = &item.fields else { panic!("`{}` has no named fields", section.ty) };
        let mut previous_documented: Option<String> = None;
        for field in &fields.named {
            let name = field.ident.as_ref().expect("named field").to_string();
            let ty = type_name(&field.ty);
            let default = match section_defaults {
                Some(table) => match table.get(&name) {
                    Some(value) => format!("`{value}`"),
                    None => panic!("[{}].{name} is not in RunConfig::default()'s TOML (renamed or skipped?): teach {} about it", section.name, file!()),
                },
                None if ty.starts_with("Option<") => "none (optional)".to_string(),
                None => "none (required)".to_string(),
            };
            let doc = paragraph(&field.attrs);
            let meaning = if doc.is_empty() {
                let shared = previous_documented.as_deref().unwrap_or_else(|| panic!("[{}].{name} has no doc comment: document it", section.name));
                format!("See `{shared}` above.")
            } else {
                previous_documented = Some(name.clone());
                doc
            };
            let type_cell = if sources.find_enum(&ty).is_some() {
                if !enums_used.contains(&ty) {
                    enums_used.push(ty.clone());
                }
                format!("[`{ty}`](#{})", ty.to_lowercase())
            } else {
                format!("`{ty}`")
            };
            out.push_str(&format!("| `{name}` | {type_cell} | {} | {} |\n", cell(&default), cell(&meaning)));
        }
    }
    if !enums_used.is_empty() {
        out.push_str("\n## Values\n\nA field of one of these types takes one of its values: a TOML string, or a number where the row names a number type.\n");
    }
    for name in &enums_used {
        let item = sources.find_enum(name).expect("found above");
        out.push_str(&format!("\n### {name}\n\n{}\n\n| value | meaning |\n|---|---|\n", paragraph(&item.attrs)));
        for variant in &item.variants {
            let value = match (&variant.fields, has_serde_word(&variant.attrs, "untagged")) {
                (syn::Fields::Unnamed(fields), true) => format!("a `{}`", fields.unnamed.iter().map(|f| type_name(&f.ty)).collect::<Vec<_>>().join(", ")),
                _ => format!("`\"{}\"`", kebab_case(&variant.ident.to_string())),
            };
            out.push_str(&format!("| {value} | {} |\n", cell(&paragraph(&variant.attrs))));
        }
    }
    out
}

/// The default config as a config file holds it, with every algorithm's section as the launcher
/// completes it.
fn default_tables() -> toml::Table {
    let mut tables: toml::Table = toml::from_str(&RunConfig::default().to_toml()).expect("the default config's TOML parses");
    for algo in cocrit_protocol::Algo::ALL {
        let config = RunConfig { run: cocrit_protocol::config::RunSection { algo, ..Default::default() }, ..Default::default() };
        let resolved = cocrit_learner::algorithms::settings::resolve(config).expect("every algorithm's defaults are valid");
        tables.insert(algo.section().to_string(), toml::Value::Table(resolved.algorithm));
    }
    tables
}

#[test]
fn the_configuration_reference_is_up_to_date() {
    let root = workspace_root();
    let page = render(&Sources::read(&root), &default_tables());
    let path = root.join(PAGE);
    if std::env::var_os("COCRIT_BLESS").is_some() {
        std::fs::create_dir_all(path.parent().expect("the page has a folder")).expect("creating the reference's folder");
        std::fs::write(&path, &page).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    if committed != page {
        let first_difference = committed
            .lines()
            .zip(page.lines())
            .enumerate()
            .find(|(_, (old, new))| old != new)
            .map(|(i, (old, new))| format!("line {}:\n  committed: {old}\n  generated: {new}", i + 1))
            .unwrap_or_else(|| format!("the committed page has {} lines, the generated one {}", committed.lines().count(), page.lines().count()));
        panic!("{PAGE} is stale (the config's doc comments or defaults changed); regenerate it with\n  {REGENERATE}\nfirst difference, {first_difference}");
    }
}

#[test]
fn every_section_of_the_default_config_is_documented_and_every_default_is_a_field() {
    let sources = Sources::read(&workspace_root());
    for (name, value) in default_tables() {
        let section = SECTIONS.iter().find(|s| s.name == name).unwrap_or_else(|| panic!("section [{name}] of RunConfig is missing from SECTIONS in {}", file!()));
        let syn::Fields::Named(fields) = &sources.find_struct(section).fields else { panic!("`{}` has no named fields", section.ty) };
        let declared: BTreeSet<String> = fields.named.iter().map(|f| f.ident.as_ref().expect("named field").to_string()).collect();
        let defaults: BTreeSet<String> = value.as_table().expect("a section is a table").keys().cloned().collect();
        assert_eq!(declared, defaults, "[{name}]: the fields of `{}` and the keys of its default differ", section.ty);
    }
}

#[test]
fn serde_names_of_enum_variants_are_kebab_case() {
    assert_eq!(kebab_case("DdpgCos"), "ddpg-cos");
    assert_eq!(kebab_case("Elementwise"), "elementwise");
    assert_eq!(kebab_case("D4pg"), "d4pg");
    // The rendering agrees with serde's for every algorithm.
    for algo in cocrit_protocol::Algo::ALL {
        assert_eq!(kebab_case(&format!("{algo:?}")), algo.name());
    }
}
