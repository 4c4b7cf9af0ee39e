//! Every file in config/ parses and validates; the default file says what the code's defaults say.

use microsteer::config::Config;

#[test]
fn every_config_file_parses() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            Config::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            seen += 1;
        }
    }
    assert!(seen >= 1, "no config files in {}", dir.display());
}

#[test]
fn sim_toml_spells_out_the_defaults() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/sim.toml");
    let mut from_file = Config::load(&path).unwrap();
    from_file.base_dir = Default::default();
    assert_eq!(from_file, Config::default());
    // And it names every key: serialising the defaults gives no key the file lacks.
    let text = std::fs::read_to_string(&path).unwrap();
    let defaults = toml::Value::try_from(Config::default()).unwrap();
    let file: toml::Value = toml::from_str(&text).unwrap();
    fn keys(prefix: &str, v: &toml::Value, out: &mut Vec<String>) {
        if let toml::Value::Table(t) = v {
            for (k, v) in t {
                let name = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                keys(&name, v, out);
                out.push(name);
            }
        }
    }
    let (mut want, mut have) = (Vec::new(), Vec::new());
    keys("", &defaults, &mut want);
    keys("", &file, &mut have);
    let missing: Vec<_> = want.iter().filter(|k| !have.contains(k)).collect();
    assert!(missing.is_empty(), "config/sim.toml lacks {missing:?}");
}
