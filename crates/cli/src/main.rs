//! The `bgfdi` binary: everything is in the library (`src/lib.rs`).

fn main() -> std::process::ExitCode {
    bgfdi_cli::main_entry()
}
