//! libtorch's CUDA kernels, loaded at run time when a command may use the GPU.
//!
//! torch-sys links `libtorch_cuda.so`, but the linker's `--as-needed` drops it from the
//! binary again: the program calls none of its symbols (its kernels and CUDA hooks register
//! themselves when the library loads). Without it libtorch never sees a GPU. Loading it
//! only for `--device auto|cuda` keeps the half second it takes off every other command.

use std::ffi::CStr;
use std::sync::OnceLock;

const LIBRARY: &CStr = c"libtorch_cuda.so";

/// Loads libtorch's CUDA library (found through the binary's rpath: libtorch's folder), once.
/// It must load before anything asks libtorch about CUDA: libtorch keeps its first answer.
/// Err: why it did not load (a CPU-only libtorch has no such library).
pub fn load_cuda() -> Result<(), String> {
    static LOADED: OnceLock<Result<(), String>> = OnceLock::new();
    LOADED.get_or_init(open).clone()
}

#[cfg(unix)]
fn open() -> Result<(), String> {
    // SAFETY: dlopen and dlerror are called with a valid C string; the handle is kept
    // open for the life of the process, as libtorch's registrations point into it.
    unsafe {
        let handle = libc::dlopen(LIBRARY.as_ptr(), libc::RTLD_NOW | libc::RTLD_GLOBAL);
        if handle.is_null() {
            let err = libc::dlerror();
            return Err(if err.is_null() {
                format!("{} did not load", LIBRARY.to_string_lossy())
            } else {
                CStr::from_ptr(err).to_string_lossy().into_owned()
            });
        }
    }
    Ok(())
}

#[cfg(not(unix))]
fn open() -> Result<(), String> {
    Err("loading libtorch's CUDA library is implemented for Unix only".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The PyPI wheel, which the build uses, carries libtorch_cuda.so beside libtorch_cpu.so:
    /// it is found through the rpath and mapped into the process, and libtorch answers
    /// whether a GPU is there (none here) instead of failing.
    #[test]
    #[cfg_attr(no_torch_cuda, ignore = "this libtorch has no CUDA library")]
    fn the_wheels_cuda_library_loads() {
        let maps = || std::fs::read_to_string("/proc/self/maps").unwrap_or_default();
        assert_eq!(load_cuda(), Ok(()));
        assert!(maps().contains("libtorch_cuda.so"));
        let _ = tch::Cuda::is_available();
    }
}
