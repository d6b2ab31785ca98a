use super::*;
use crate::alarm::Level;

pub(crate) fn tr(key: &str, phase: Phase) -> Transition {
    Transition {
        target: "t".into(),
        rule: "r".into(),
        kind: "abs".into(),
        level: Level::Alarm,
        phase,
        value: 1.0,
        threshold: 0.5,
        unit: "mm".into(),
        since_ms: 1,
        at_ms: 2,
        fingerprint: "f".into(),
        idempotency_key: key.into(),
        unit_name: "u".into(),
    }
}

fn keys(o: &Outbox, sink: &str) -> Vec<String> {
    o.pending(sink, 100)
        .into_iter()
        .map(|e| e.transition.idempotency_key)
        .collect()
}

#[test]
fn entries_survive_reopening_and_leave_when_removed() {
    let dir = tempfile::tempdir().unwrap();
    {
        let o = Outbox::open(dir.path(), 10);
        assert_eq!(o.status().state, "disk");
        o.push(&["a", "b"], &tr("k1", Phase::Firing)).unwrap();
        o.push(&["a", "b"], &tr("k2", Phase::Resolved)).unwrap();
        // The same transition twice is one entry.
        o.push(&["a"], &tr("k2", Phase::Resolved)).unwrap();
    }
    let o = Outbox::open(dir.path(), 10);
    assert_eq!(keys(&o, "a"), ["k1", "k2"]);
    assert_eq!(keys(&o, "b"), ["k1", "k2"]);
    let first = o.pending("a", 1);
    o.record_attempt(&[first[0].id]);
    assert_eq!(o.pending("a", 1)[0].attempts, 1);
    o.remove(&[first[0].id]);
    assert_eq!(keys(&o, "a"), ["k2"]);
    assert_eq!(keys(&o, "b"), ["k1", "k2"], "queues are independent");
    assert_eq!(o.sinks(), ["a", "b"]);
    assert_eq!(o.status().pending, 3);
}

#[test]
fn a_full_queue_drops_the_oldest_resolved_first_then_the_oldest() {
    for o in [
        Outbox::open(tempfile::tempdir().unwrap().keep().as_path(), 3),
        Outbox::memory(3, "test"),
    ] {
        o.push(&["a"], &tr("f1", Phase::Firing)).unwrap();
        o.push(&["a"], &tr("r1", Phase::Resolved)).unwrap();
        o.push(&["a"], &tr("f2", Phase::Firing)).unwrap();
        assert_eq!(o.push(&["a"], &tr("r2", Phase::Resolved)).unwrap(), 1);
        assert_eq!(keys(&o, "a"), ["f1", "f2", "r2"]);
        o.push(&["a"], &tr("f3", Phase::Firing)).unwrap();
        assert_eq!(keys(&o, "a"), ["f1", "f2", "f3"]);
        o.push(&["a"], &tr("f4", Phase::Firing)).unwrap();
        assert_eq!(keys(&o, "a"), ["f2", "f3", "f4"]);
        let s = o.status();
        assert_eq!((s.dropped, s.dropped_resolved), (3, 2));
    }
}

fn set_query_only(o: &Outbox, on: bool) {
    let g = lock(&o.inner);
    let db = g.db.as_ref().unwrap();
    db.pragma_update(None, "query_only", on).unwrap();
}

/// Issue #21: entries that went to memory while the file refused writes go to the file
/// at the first write that works again, even if no delivery ever succeeds, and the
/// status follows; after a "crash" (reopening) every entry is there.
#[test]
fn memory_entries_move_to_disk_once_a_write_succeeds() {
    let dir = tempfile::tempdir().unwrap();
    {
        let o = Outbox::open(dir.path(), 10);
        o.push(&["a"], &tr("k1", Phase::Firing)).unwrap();
        set_query_only(&o, true);
        o.push(&["a"], &tr("k2", Phase::Resolved)).unwrap();
        o.push(&["a"], &tr("k3", Phase::Firing)).unwrap();
        assert_eq!(o.status().state, "memory");
        // A failed delivery while the file still refuses writes: still in memory.
        let ids: Vec<i64> = o.pending("a", 10).iter().map(|e| e.id).collect();
        o.record_attempt(&ids);
        assert_eq!(o.status().state, "memory");
        // Space returns; the receiver still fails.
        set_query_only(&o, false);
        o.record_attempt(&ids);
        let s = o.status();
        assert_eq!((s.state, s.pending), ("disk", 3), "{s:?}");
        assert!(o.pending("a", 10).iter().all(|e| e.id > 0));
        // Dropped without delivery: a crash.
    }
    let o = Outbox::open(dir.path(), 10);
    assert_eq!(keys(&o, "a"), ["k1", "k2", "k3"]);
    let e = o.pending("a", 10);
    assert_eq!(
        e.iter().map(|e| e.attempts).collect::<Vec<_>>(),
        // k1 was on disk all along: its first attempt fell on the refusing file.
        [1, 2, 2],
        "attempts counted in memory are kept"
    );

    // A new transition is the write that succeeds: memory entries go first, in order.
    let o = Outbox::open(tempfile::tempdir().unwrap().keep().as_path(), 10);
    set_query_only(&o, true);
    o.push(&["a"], &tr("m1", Phase::Firing)).unwrap();
    set_query_only(&o, false);
    o.push(&["a"], &tr("m2", Phase::Resolved)).unwrap();
    assert_eq!(o.status().state, "disk");
    assert_eq!(keys(&o, "a"), ["m1", "m2"]);
}

#[test]
fn an_unopenable_file_falls_back_to_memory() {
    let dir = tempfile::tempdir().unwrap();
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, "not a folder").unwrap();
    let o = Outbox::open(&blocker.join("sub"), 5);
    let s = o.status();
    assert_eq!(s.state, "memory");
    assert!(s.reason.is_some());
    o.push(&["a"], &tr("k", Phase::Firing)).unwrap();
    let e = o.pending("a", 10);
    assert_eq!(e.len(), 1);
    assert!(e[0].id < 0);
    o.remove(&[e[0].id]);
    assert_eq!(o.len("a"), 0);
}

#[test]
fn firing_levels_follow_the_committed_transitions_across_reopening() {
    let dir = tempfile::tempdir().unwrap();
    let fp = |f: &str, key: &str, phase| Transition {
        fingerprint: f.into(),
        ..tr(key, phase)
    };
    {
        let o = Outbox::open(dir.path(), 10);
        o.push(&["a"], &fp("f1", "k1", Phase::Firing)).unwrap();
        o.push(&["a"], &fp("f2", "k2", Phase::Firing)).unwrap();
        o.push(&["a"], &fp("f2", "k3", Phase::Resolved)).unwrap();
        // Delivery does not change what is firing.
        let ids: Vec<i64> = o.pending("a", 10).iter().map(|e| e.id).collect();
        o.remove(&ids);
    }
    let o = Outbox::open(dir.path(), 10);
    let firing: Vec<String> = o.firing().into_iter().map(|t| t.idempotency_key).collect();
    assert_eq!(firing, ["k1"]);
    o.push(&["a"], &fp("f1", "k4", Phase::Resolved)).unwrap();
    assert!(Outbox::open(dir.path(), 10).firing().is_empty());

    // In memory (no file): the same answers, for this run.
    let m = Outbox::memory(10, "test");
    m.push(&["a"], &fp("f1", "k1", Phase::Firing)).unwrap();
    assert_eq!(m.firing().len(), 1);
    m.push(&["a"], &fp("f1", "k2", Phase::Resolved)).unwrap();
    assert!(m.firing().is_empty());
}
