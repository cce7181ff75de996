//! `etc/default.toml` lists every parameter of the server with its built-in default:
//! it parses to exactly `ServerConfig::default()`, key for key, so it cannot drift.

use locus_server::config::ServerConfig;

fn default_file() -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../etc/default.toml");
    std::fs::read_to_string(path).expect("etc/default.toml exists")
}

#[test]
fn etc_default_toml_is_the_built_in_configuration() {
    let text = default_file();
    let parsed = ServerConfig::from_toml(&text).expect("etc/default.toml is a valid config");
    assert_eq!(parsed, ServerConfig::default());
}

#[test]
fn etc_default_toml_names_every_parameter() {
    // Serde fills a missing key with its default, so equality alone would not notice a
    // parameter left out of the file: compare the documents key for key as well.
    let file: toml::Value = toml::from_str(&default_file()).expect("parses as TOML");
    let built_in = toml::Value::try_from(ServerConfig::default()).expect("serializes");
    if file != built_in {
        panic!(
            "etc/default.toml differs from the built-in defaults; they serialize as:\n{}",
            toml::to_string(&built_in).unwrap_or_default()
        );
    }
}
