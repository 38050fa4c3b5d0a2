//! Shared by the integration tests: the external tools `make test` provides.

/// The value of a tool variable (`MOGRAS_PYTHON`, `MOGRAS_GLTF_VALIDATOR`), or `None` with a
/// message saying what was skipped; with `MOGRAS_REQUIRE_TOOLS=1` a missing tool fails.
pub fn tool(var: &str, skipped: &str) -> Option<String> {
    match std::env::var(var) {
        Ok(v) if !v.is_empty() => Some(v),
        _ => {
            assert!(
                std::env::var("MOGRAS_REQUIRE_TOOLS").as_deref() != Ok("1"),
                "{var} is not set but MOGRAS_REQUIRE_TOOLS=1"
            );
            eprintln!("skipped {skipped}: {var} is not set (run through `make test`)");
            None
        }
    }
}

/// Runs the Khronos glTF-Validator (`MOGRAS_GLTF_VALIDATOR`, tools/gltf/validate.mjs) on
/// `bytes`, written to a temporary `label.glb`; skipped with a message when the tool is not
/// set (failing under `MOGRAS_REQUIRE_TOOLS=1`).
#[allow(dead_code)] // not every test binary that includes this module validates glTF
pub fn khronos_validate(bytes: &[u8], label: &str) {
    let Some(script) = tool("MOGRAS_GLTF_VALIDATOR", &format!("Khronos validation of {label}")) else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("mogras-gltf-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join(format!("{label}.glb"));
    std::fs::write(&file, bytes).unwrap();
    let out = std::process::Command::new("node").arg(&script).arg(&file).output().expect("node runs");
    let report = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "glTF-Validator found errors in {label}:\n{report}");
    let _ = std::fs::remove_file(&file);
}
