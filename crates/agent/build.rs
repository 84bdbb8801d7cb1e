include!("../../build/torch_rpath.rs");

/// Builds `csrc/` (the operation counter of `indrive bench learner`, and the fused Adam
/// step that tch does not bind) against libtorch's headers, with the C++ ABI that
/// torch-sys builds its own C++ with.
fn main() {
    println!("cargo:rerun-if-changed=csrc/op_count.cpp");
    println!("cargo:rerun-if-changed=csrc/adam.cpp");
    println!("cargo:rerun-if-env-changed=LIBTORCH_CXX11_ABI");
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".into());
    let Some(lib) = link_torch() else { return };
    let include = std::path::Path::new(&lib).join("../include");
    cc::Build::new()
        .cpp(true)
        .pic(true)
        .warnings(false)
        .include(&include)
        .flag("-std=c++17")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        // As libtorch's release build: its headers lay out some classes by NDEBUG.
        .define("NDEBUG", None)
        .file("csrc/op_count.cpp")
        .file("csrc/adam.cpp")
        .compile("indrive_torch_extra");
    println!("cargo:rustc-link-search=native={lib}");
    println!("cargo:rustc-link-lib=dylib=torch_cpu");
    println!("cargo:rustc-link-lib=dylib=c10");
}
