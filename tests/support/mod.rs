//! Shared by the integration tests: the external tools `make test` provides.

/// The value of a tool variable (`MOGRAS_PYTHON`, `MOGRAS_GLTF_VALIDATOR`), or `None` with a
/// message saying what was skipped; with `MOGRAS_REQUIRE_TOOLS=1` a missing tool fails.
pub fn tool(var: &str, skipped: &str) -> Option<String> {
    match std::env::var(var) {
        Ok(v) if !v.is_empty() => Some(v),
        _ => {
            assert!(std::env::var("MOGRAS_REQUIRE_TOOLS").as_deref() != Ok("1"), "{var} is not set but MOGRAS_REQUIRE_TOOLS=1");
            eprintln!("skipped {skipped}: {var} is not set (run through `make test`)");
            None
        }
    }
}
