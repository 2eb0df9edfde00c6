fn main() {
    // Like other Unix tools: `dldl robot info | head` ends quietly instead of panicking.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    if let Err(e) = dldl::cli::run(dldl::cli::Cli::parse_args()) {
        if dldl::interrupt::is_interrupted(&e) {
            eprintln!("{e:#}");
            std::process::exit(dldl::interrupt::exit_status());
        }
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
