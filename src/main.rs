//! The `sar-adapt` command: a thin shell over the library's [`sar_adapt::cli`].

fn main() {
    std::process::exit(sar_adapt::cli::main());
}
