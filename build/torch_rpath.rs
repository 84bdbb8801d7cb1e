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

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-env-changed=PATH");
    match torch_lib_dir() {
        Some(dir) => println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}"),
        None => println!("cargo:warning=libtorch not found: run through ./indrive or scripts/test, which set up the Python environment"),
    }
}
