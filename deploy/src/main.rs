fn main() -> std::process::ExitCode {
    falcon_deploy::roles::main()
}
