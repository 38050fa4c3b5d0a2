//! Without a loadable ONNX Runtime the onnx backend reports how to install one (no panic).
//! Its own test binary: the runtime is loaded once per process.

#[test]
fn an_unloadable_runtime_is_an_error_that_says_how_to_install_one() {
    // A file that exists but is no shared library (made here: a path named at compile time
    // can be another checkout's when a target directory is shared).
    let fake = std::env::temp_dir().join(format!("mogras-no-runtime-{}.so", std::process::id()));
    std::fs::write(&fake, b"not a shared library").unwrap();
    std::env::set_var("ORT_DYLIB_PATH", &fake);
    let e = onnxrt::runtime().expect_err("a text file is not ONNX Runtime");
    let msg = e.to_string();
    assert!(
        msg.contains("ORT_DYLIB_PATH") && msg.contains("pip install onnxruntime") && msg.contains("did not load"),
        "{msg}"
    );
    // Asking again gives the same answer (the first attempt is remembered, not retried).
    assert_eq!(onnxrt::runtime().err().unwrap().to_string(), msg);
    let e = infill::onnx::OnnxDenoiser::from_bytes(b"", "model.onnx").err().unwrap();
    assert!(e.to_string().contains("make tools"), "{e}");
    let _ = std::fs::remove_file(&fake);
}
