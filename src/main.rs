fn main() -> std::process::ExitCode {
    trajbench::cli::main()
}
