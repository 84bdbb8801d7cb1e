// Shared by the build scripts of the crates that link libtorch (`include!`d): finds the
// folder of libtorch's shared libraries and records it as the binaries' rpath, so that
// they start without LD_LIBRARY_PATH. libtorch comes from the PyPI torch wheel in the
// project's virtual environment (see scripts/env.sh), or from LIBTORCH when set.

fn torch_lib_dir() -> Option<String> {
    if let Ok(dir) = std::env::var("LIBTORCH") {
        return Some(format!("{dir}/lib"));
    }
    let code = "import os, torch; print(os.path.join(os.path.dirname(torch.__file__), 'lib'))";
    for python in ["python3", "python"] {
        if let Ok(out) = std::process::Command::new(python).args(["-c", code]).output() {
            if out.status.success() {
                return Some(String::from_utf8_lossy(&out.stdout).trim().to_string());
            }
        }
    }
    None
}

/// Records libtorch's folder as the binaries' rpath; returns that folder where found.
fn link_torch() -> Option<String> {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-env-changed=PATH");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=../../build/torch_rpath.rs");
    // `no_torch_cuda`: this libtorch has no CUDA library, and the tests that load it are
    // listed as ignored.
    println!("cargo::rustc-check-cfg=cfg(no_torch_cuda)");
    let dir = torch_lib_dir();
    match &dir {
        Some(dir) => {
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
            if !std::path::Path::new(dir).join("libtorch_cuda.so").exists() {
                println!("cargo:rustc-cfg=no_torch_cuda");
            }
        }
        None => println!("cargo:warning=libtorch not found: run through ./indrive or scripts/test, which set up the Python environment"),
    }
    dir
}
