pub fn run(
    _m: &std::path::Path,
    _o: &std::path::Path,
    _r: usize,
    _f: bool,
) -> anyhow::Result<std::process::ExitCode> {
    anyhow::bail!("not yet")
}
