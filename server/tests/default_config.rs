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

#[test]
fn the_commented_auth_and_tls_keys_of_etc_default_toml_parse() {
    // [tls] and [[auth.tokens]] have no keys by default, so the file shows them as
    // comments: uncommented (with a real hash), they must be a valid config.
    let text = default_file();
    let entry: Vec<&str> = text
        .lines()
        .filter_map(|l| l.strip_prefix("#   "))
        .collect();
    let tls_section = text.split("\n[tls]\n").nth(1).expect("[tls] section");
    let tls: Vec<&str> = tls_section
        .lines()
        .map_while(|l| l.strip_prefix("# "))
        .collect();
    let doc = format!("[tls]\n{}\n{}\n", tls.join("\n"), entry.join("\n"))
        .replace("64 hex digits", &locus_server::auth::hash_token("t"));
    let config = ServerConfig::from_toml(&doc).unwrap_or_else(|e| panic!("{e}\n{doc}"));
    assert_eq!(config.auth.tokens.len(), 1, "{doc}");
    assert_eq!(config.auth.tokens[0].robots, ["r1"]);
    assert!(config.tls.cert.is_some() && config.tls.key.is_some());
    assert!(config.tls.client_ca.is_some());
}

#[test]
fn the_store_section_keeps_the_library_in_memory() {
    // `[store]` is in the file, and its default (data_dir "") means no store: the
    // in-process tests write no files unless they set a data_dir.
    let file: toml::Value = toml::from_str(&default_file()).expect("parses as TOML");
    assert!(
        file.get("store")
            .is_some_and(|s| s.get("data_dir").is_some())
    );
    let c = ServerConfig::default();
    assert_eq!(c.store.dir(), None);
    let mut none = c.clone();
    none.store.data_dir = "none".into();
    assert_eq!(none.store.dir(), None);
    none.store.data_dir = "/var/lib/locus".into();
    assert_eq!(none.store.dir(), Some("/var/lib/locus".into()));
    let e = ServerConfig::from_toml("[store]\nsnapshot_interval_s = 0\n").unwrap_err();
    assert!(e.contains("store.snapshot_interval_s"), "{e}");
}
