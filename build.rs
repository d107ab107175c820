//! Generates the FFI for PETSc and parallel HDF5 from Debian's headers.
//!
//! PETSc's pkg-config file gives no MPI include path, so that comes from
//! `mpicc --showme:compile`. MPI types are block-listed and taken from
//! `mpi::ffi` so rsmpi communicators pass into PETSc without casts.

use std::env;
use std::path::PathBuf;
use std::process::Command;

fn pkg_config(args: &[&str]) -> Vec<String> {
    let out = Command::new("pkg-config")
        .args(args)
        .output()
        .expect("pkg-config not found: run scripts/install-deps");
    if !out.status.success() {
        panic!(
            "pkg-config {:?} failed: {} (run scripts/install-deps)",
            args,
            String::from_utf8_lossy(&out.stderr)
        );
    }
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .map(str::to_owned)
        .collect()
}

fn mpi_include_flags() -> Vec<String> {
    let out = Command::new("mpicc")
        .arg("--showme:compile")
        .output()
        .expect("mpicc not found: run scripts/install-deps");
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .filter(|f| f.starts_with("-I"))
        .map(str::to_owned)
        .collect()
}

fn emit_link_flags(flags: &[String]) {
    for f in flags {
        if let Some(dir) = f.strip_prefix("-L") {
            println!("cargo:rustc-link-search=native={dir}");
            println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
        } else if let Some(lib) = f.strip_prefix("-l") {
            println!("cargo:rustc-link-lib={lib}");
        }
    }
}

fn generate(name: &str, header: &str, includes: &[String], allow: &str) {
    let out_dir = PathBuf::from(env::var("OUT_DIR").unwrap());
    let bindings = bindgen::Builder::default()
        .header_contents(&format!("{name}_wrapper.h"), header)
        .clang_args(includes)
        .allowlist_function(allow)
        .allowlist_type(allow)
        .allowlist_var(allow)
        .blocklist_type("MPI_.*|ompi_.*")
        .default_enum_style(bindgen::EnumVariation::Consts)
        .prepend_enum_name(false)
        .generate_cstr(true)
        .layout_tests(false)
        .generate_comments(false)
        .derive_default(true)
        .generate()
        .unwrap_or_else(|e| panic!("bindgen failed for {name}: {e}"));
    bindings
        .write_to_file(out_dir.join(format!("{name}_bindings.rs")))
        .expect("cannot write bindings");
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");

    let mpi_inc = mpi_include_flags();

    let petsc_cflags = pkg_config(&["--cflags", "PETSc"]);
    let mut petsc_inc: Vec<String> = petsc_cflags.into_iter().filter(|f| f.starts_with("-I")).collect();
    petsc_inc.extend(mpi_inc.iter().cloned());
    emit_link_flags(&pkg_config(&["--libs", "PETSc"]));
    generate(
        "petsc",
        "#include <petscsnes.h>\n",
        &petsc_inc,
        "(Petsc|Mat|Vec|KSP|PC|IS|SNES|PETSC_|petsc).*",
    );

    let hdf5_cflags = pkg_config(&["--cflags", "hdf5-openmpi"]);
    let hdf5_inc: Vec<String> = hdf5_cflags.into_iter().filter(|f| f.starts_with("-I")).collect();
    emit_link_flags(&pkg_config(&["--libs", "hdf5-openmpi"]));
    generate(
        "hdf5",
        "#define H5_USE_110_API 1\n#include <hdf5.h>\n",
        &hdf5_inc,
        "(H5|h5|hid_t|herr_t|hsize_t|hssize_t|htri_t).*",
    );
}
