//! SIGINT, SIGTERM and SIGHUP end the process without leaving a temporary output behind: they
//! are blocked in every thread and taken by one thread of their own, which removes the
//! temporary files being written ([`sampar_core::output::abandon_temporaries`]) and then ends
//! the process by the same signal (its exit status says which).

/// Installs the handling. Call it first in `main`, before any other thread starts: threads
/// inherit the blocked signals of the thread that starts them.
pub fn install() {
    #[cfg(unix)]
    // SAFETY: plain libc calls on a signal set this function owns; the mask is changed for
    // the calling thread only, and the waiting thread owns its copy of the set.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
            libc::sigaddset(&mut set, sig);
        }
        if libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut()) != 0 {
            return;
        }
        let spawned = std::thread::Builder::new()
            .name("signals".into())
            .spawn(move || {
                let mut sig: libc::c_int = 0;
                if libc::sigwait(&set, &mut sig) != 0 {
                    return;
                }
                sampar_core::output::abandon_temporaries();
                // Die of the signal itself: its default action, unblocked in this thread.
                libc::signal(sig, libc::SIG_DFL);
                libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
                libc::raise(sig);
                libc::_exit(128 + sig);
            });
        if spawned.is_err() {
            // No thread to take them: let the signals act as before.
            libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
        }
    }
}
