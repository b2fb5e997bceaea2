fn main() {
    // cfg.toml (gitignored) must exist so the build-time configuration is never committed.
    if !std::path::Path::new("cfg.toml").exists() {
        panic!("copy cfg.toml.example to cfg.toml and fill in Wi-Fi, station and robot id");
    }
    embuild::espidf::sysenv::output();
}
