//! Real-time scheduling for the capture and tracker threads (`[pipeline] realtime_priority`).
//!
//! On a small field computer the tracker shares two or four cores with the HTTP server,
//! the store, log shipping and whatever else the unit runs. Under the default scheduler a
//! busy neighbour can keep the tracker off the CPU for tens of milliseconds; frames then
//! queue in the ring and the latency tail grows by that much. `SCHED_FIFO` lets the two
//! pipeline threads run as soon as a frame is there. The kernel's real-time throttling
//! (`/proc/sys/kernel/sched_rt_runtime_us`, 95 % by default) keeps a runaway thread from
//! freezing the machine.
//!
//! Setting it needs `CAP_SYS_NICE` or an `RLIMIT_RTPRIO` of at least the priority (systemd:
//! `LimitRTPRIO=`); without either the daemon logs a warning and runs on the default
//! scheduler.

use thread_priority::{
    set_thread_priority_and_policy, thread_native_id, RealtimeThreadSchedulePolicy, ThreadPriority,
    ThreadPriorityValue, ThreadSchedulePolicy,
};

/// Highest priority the config accepts (the kernel's maximum for `SCHED_FIFO`).
pub const MAX_REALTIME_PRIORITY: u8 = 99;

/// Puts the calling thread under `SCHED_FIFO` at `priority` (1 to 99); 0 leaves it alone.
/// The error says why the kernel refused, with the usual remedy.
pub fn raise_current_thread(priority: u8) -> Result<(), String> {
    if priority == 0 {
        return Ok(());
    }
    let value = ThreadPriorityValue::try_from(priority.min(MAX_REALTIME_PRIORITY))
        .map_err(|e| format!("priority {priority}: {e}"))?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| {
        format!(
            "SCHED_FIFO priority {priority} refused ({e:?}); the daemon needs CAP_SYS_NICE or \
             an RLIMIT_RTPRIO of at least {priority} (systemd: LimitRTPRIO={priority})"
        )
    })
}

/// As [`raise_current_thread`], logging the outcome for the thread called `thread`.
pub(crate) fn apply(priority: u8, thread: &str) {
    if priority == 0 {
        return;
    }
    match raise_current_thread(priority) {
        Ok(()) => tracing::info!(thread, priority, "real-time scheduling (SCHED_FIFO) on"),
        Err(e) => tracing::warn!(thread, error = %e, "running on the default scheduler"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_is_a_no_op() {
        assert_eq!(raise_current_thread(0), Ok(()));
    }

    #[test]
    fn a_refusal_names_the_remedy_and_a_grant_sticks() {
        // Run on a thread of its own: the test runner's threads must keep their policy.
        let r = std::thread::spawn(|| {
            let r = raise_current_thread(5);
            let policy = thread_priority::unix::thread_schedule_policy();
            (r, policy)
        })
        .join()
        .unwrap();
        match r {
            (Ok(()), policy) => assert_eq!(
                policy.unwrap(),
                ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo)
            ),
            (Err(e), _) => assert!(e.contains("LimitRTPRIO=5"), "{e}"),
        }
    }
}
