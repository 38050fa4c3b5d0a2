//! The process's one ONNX Runtime environment, shared by every stage with an ONNX backend
//! (the infill's denoiser, the grasp's candidate model).
//!
//! ONNX Runtime is not linked: `ort` loads the shared library named by `ORT_DYLIB_PATH` at
//! run time (feature `load-dynamic`, runtime 1.20 or newer). `make tools` installs the
//! `onnxruntime` wheel into `.venv` and `make test` points the variable at its library.

use std::path::PathBuf;
use std::sync::OnceLock;

use anyhow::anyhow;
use ort::environment::Environment;

/// What to do when no runtime is found.
pub const INSTALL_HINT: &str = "the onnx backend needs ONNX Runtime (1.20 or newer): run `make tools` (or `pip install onnxruntime`) and set ORT_DYLIB_PATH to the library inside the package, .../site-packages/onnxruntime/capi/libonnxruntime.so.<version>";

/// The runtime library named by the value of `ORT_DYLIB_PATH` (`None`: unset), checked to be
/// a file.
pub fn dylib_path(var: Option<&str>) -> Result<PathBuf, String> {
    let Some(v) = var.filter(|v| !v.is_empty()) else {
        return Err(format!("ORT_DYLIB_PATH is not set; {INSTALL_HINT}"));
    };
    let p = PathBuf::from(v);
    if !p.is_file() {
        return Err(format!("ORT_DYLIB_PATH = {v} is not a file; {INSTALL_HINT}"));
    }
    Ok(p)
}

static RUNTIME: OnceLock<Result<Environment, String>> = OnceLock::new();

/// The process's ONNX Runtime environment, loaded once from `ORT_DYLIB_PATH`. A missing or
/// unloadable library is an error that says how to install one, never a panic (the loader is
/// called inside `catch_unwind` in case a version of `ort` panics).
pub fn runtime() -> anyhow::Result<&'static Environment> {
    let env = RUNTIME.get_or_init(|| {
        let path = dylib_path(std::env::var("ORT_DYLIB_PATH").ok().as_deref())?;
        let shown = path.display().to_string();
        let loaded = std::panic::catch_unwind(move || -> Result<Environment, String> {
            let builder = ort::init_from(&path).map_err(|e| e.to_string())?;
            builder.with_name("mogras").with_telemetry(false).build().map_err(|e| e.to_string())
        });
        match loaded {
            Ok(Ok(env)) => Ok(env),
            Ok(Err(e)) => Err(format!("ONNX Runtime at ORT_DYLIB_PATH = {shown} did not load: {e}; {INSTALL_HINT}")),
            Err(_) => Err(format!("loading ONNX Runtime from ORT_DYLIB_PATH = {shown} panicked; {INSTALL_HINT}")),
        }
    });
    env.as_ref().map_err(|e| anyhow!("{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_library_path_is_checked_with_a_message_that_says_how_to_install() {
        let e = dylib_path(None).unwrap_err();
        assert!(
            e.contains("ORT_DYLIB_PATH is not set")
                && e.contains("pip install onnxruntime")
                && e.contains("make tools"),
            "{e}"
        );
        let e = dylib_path(Some("")).unwrap_err();
        assert!(e.contains("not set"), "{e}");
        let e = dylib_path(Some("/nonexistent/libonnxruntime.so.1.20.0")).unwrap_err();
        assert!(e.contains("is not a file") && e.contains("libonnxruntime.so"), "{e}");
        // A file made now, not one named at compile time: a test binary that a shared target
        // directory reuses from another checkout must not depend on that checkout's files.
        let file = std::env::temp_dir().join(format!("mogras-onnxrt-check-{}", std::process::id()));
        std::fs::write(&file, b"not a library").unwrap();
        let ok = dylib_path(Some(file.to_str().unwrap())).is_ok();
        std::fs::remove_file(&file).ok();
        assert!(ok, "an existing file passes the check (loading it is the loader's job)");
    }
}
