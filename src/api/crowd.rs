//! Connection exhaustion (issue #21, item 4): who holds the connection slots, and what to
//! close when they run out.
//!
//! Every open connection is registered with its client address and whether a request is in
//! flight. Three rules keep one client (or a few hundred idle sockets) from locking others
//! out:
//!
//! 1. **Per address.** At most `[server] max_connections_per_client` connections per client
//!    IP address. A new connection from an address at its cap closes that address's
//!    connection idle the longest (if one has been idle `crowded_idle_s`), or is closed at
//!    once.
//! 2. **Near the cap.** Once `max_connections - reserve` connections are open, each new
//!    connection closes the connection idle the longest in the whole server (never sent a
//!    request, or keep-alive between requests) once it has been idle `crowded_idle_s`: far
//!    sooner than `header_read_timeout_s`. A connection with a request in flight is never
//!    closed.
//! 3. **The reserve.** A connection accepted while `max_connections - reserve` or more are
//!    open serves only `/api/v1/health` and requests with the right bearer token; anything
//!    else gets 503 and the connection is closed. So health probes and authenticated
//!    clients get in even when the other slots are busy. The reserve is
//!    `reserve_connections`, at most an eighth of `max_connections` (0 for tiny caps).
//!
//! Loopback tests (every client is 127.0.0.1) see rule 1 as one client: an exhaustion
//! client and a health poller from the same address are told apart by rule 1's "idle the
//! longest" (the poller's connection is busy or new), not by address.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use tokio::sync::Notify;

/// The limits (from `[server]`).
#[derive(Clone, Copy, Debug)]
pub struct CrowdLimits {
    pub max_connections: usize,
    pub per_client: usize,
    pub reserve: usize,
    pub crowded_idle: Duration,
}

impl CrowdLimits {
    /// The reserve in effect: at most an eighth of the cap.
    fn reserve(&self) -> usize {
        self.reserve.min(self.max_connections / 8)
    }

    /// Connections open from which idle ones get closed for newcomers (and newcomers are
    /// reserved, when there is a reserve).
    fn crowded_at(&self) -> usize {
        self.max_connections.saturating_sub(self.reserve())
    }
}

/// One open connection as the registry sees it; shared with its task and its requests.
pub struct ConnInfo {
    id: u64,
    addr: IpAddr,
    /// Accepted into the reserve: health and authenticated requests only.
    pub reserved: bool,
    in_flight: AtomicU32,
    /// When it last became idle (accept, or the end of its last request).
    idle_since: Mutex<Instant>,
    /// Its task serves it (a connection still waiting for a slot is never evicted).
    started: AtomicBool,
    /// Its task stopped serving HTTP (ended, or handed the socket to a WebSocket).
    done: AtomicBool,
    /// Chosen to be closed.
    evicting: AtomicBool,
    /// Wakes its task to close it.
    pub evict: Notify,
    registry: Arc<Registry>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl ConnInfo {
    /// Marks a request in flight until the guard drops.
    pub fn begin(self: &Arc<Self>) -> Busy {
        self.in_flight.fetch_add(1, Ordering::Relaxed);
        Busy(self.clone())
    }

    /// Its task starts serving it.
    pub fn started(&self) {
        *lock(&self.idle_since) = Instant::now();
        self.started.store(true, Ordering::Relaxed);
    }

    /// Its task no longer serves HTTP on it (nothing left to close by eviction).
    pub fn finished(&self) {
        self.done.store(true, Ordering::Relaxed);
    }

    fn evictable(&self, now: Instant, idle: Duration) -> Option<Instant> {
        if !self.started.load(Ordering::Relaxed)
            || self.done.load(Ordering::Relaxed)
            || self.evicting.load(Ordering::Relaxed)
            || self.in_flight.load(Ordering::Relaxed) > 0
        {
            return None;
        }
        let since = *lock(&self.idle_since);
        (now.saturating_duration_since(since) >= idle).then_some(since)
    }
}

impl Drop for ConnInfo {
    fn drop(&mut self) {
        let mut g = lock(&self.registry.inner);
        g.conns.remove(&self.id);
        if let Some(n) = g.per_addr.get_mut(&self.addr) {
            *n = n.saturating_sub(1);
            if *n == 0 {
                g.per_addr.remove(&self.addr);
            }
        }
    }
}

/// A request in flight (see [`ConnInfo::begin`]).
pub struct Busy(Arc<ConnInfo>);

impl Drop for Busy {
    fn drop(&mut self) {
        *lock(&self.0.idle_since) = Instant::now();
        self.0.in_flight.fetch_sub(1, Ordering::Relaxed);
    }
}

#[derive(Default)]
struct Inner {
    conns: HashMap<u64, std::sync::Weak<ConnInfo>>,
    per_addr: HashMap<IpAddr, usize>,
    next_id: u64,
}

/// Every open connection (see the module doc).
pub struct Registry {
    limits: CrowdLimits,
    inner: Mutex<Inner>,
    /// Connections closed to make room (rules 1 and 2), since start.
    pub evicted: AtomicU64,
    /// Connections refused at once (rule 1, nothing idle to close), since start.
    pub refused: AtomicU64,
}

/// What to do with a connection just accepted.
pub enum Admission {
    /// Serve it (once a slot is free).
    Admit(Arc<ConnInfo>),
    /// Close it now (its address is at its cap and all of its connections are busy).
    Refuse,
}

impl Registry {
    pub fn new(limits: CrowdLimits) -> Arc<Self> {
        Arc::new(Self {
            limits,
            inner: Mutex::default(),
            evicted: AtomicU64::new(0),
            refused: AtomicU64::new(0),
        })
    }

    /// Closes the connection idle the longest (of `addr`, or of anyone), idle at least
    /// `crowded_idle`. Whether one was found.
    ///
    /// Every connection looked at is upgraded into `hold`, which the caller must drop only
    /// after the registry's lock: a connection whose task drops its own reference meanwhile
    /// is then dropped by that upgrade, and its `Drop` takes the registry's lock. Dropped here,
    /// under the lock, it deadlocked both of the server's workers under a connection flood
    /// (found by `rel4_exhaustion` on a fresh-clone CI run).
    fn evict_one(&self, g: &Inner, addr: Option<IpAddr>, hold: &mut Vec<Arc<ConnInfo>>) -> bool {
        let now = Instant::now();
        let first = hold.len();
        hold.extend(
            g.conns
                .values()
                .filter_map(std::sync::Weak::upgrade)
                .filter(|c| addr.is_none_or(|a| c.addr == a)),
        );
        let victim = hold[first..]
            .iter()
            .filter_map(|c| c.evictable(now, self.limits.crowded_idle).map(|t| (t, c)))
            .min_by_key(|(t, _)| *t);
        match victim {
            Some((_, c)) => {
                c.evicting.store(true, Ordering::Relaxed);
                c.evict.notify_one();
                self.evicted.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(client = %c.addr, "closing an idle connection to make room");
                true
            }
            None => false,
        }
    }

    /// Registers a connection from `addr` (rules 1 to 3 of the module doc).
    pub fn admit(self: &Arc<Self>, addr: IpAddr) -> Admission {
        // Declared before the guard: dropped after it ([`Registry::evict_one`]).
        let mut hold = Vec::new();
        let mut g = lock(&self.inner);
        let from_addr = g.per_addr.get(&addr).copied().unwrap_or(0);
        if from_addr >= self.limits.per_client.max(1) && !self.evict_one(&g, Some(addr), &mut hold)
        {
            self.refused.fetch_add(1, Ordering::Relaxed);
            tracing::debug!(client = %addr, "connection refused: too many from this address");
            return Admission::Refuse;
        }
        let open = g.conns.len();
        let crowded = open >= self.limits.crowded_at();
        if crowded {
            self.evict_one(&g, None, &mut hold);
        }
        let reserved = crowded && self.limits.reserve() > 0;
        let id = g.next_id;
        g.next_id += 1;
        let c = Arc::new(ConnInfo {
            id,
            addr,
            reserved,
            in_flight: AtomicU32::new(0),
            idle_since: Mutex::new(Instant::now()),
            started: AtomicBool::new(false),
            done: AtomicBool::new(false),
            evicting: AtomicBool::new(false),
            evict: Notify::new(),
            registry: self.clone(),
        });
        g.conns.insert(id, Arc::downgrade(&c));
        *g.per_addr.entry(addr).or_default() += 1;
        Admission::Admit(c)
    }

    /// While no slot is free: closes the connection idle the longest, if any qualifies now.
    pub fn make_room(&self) {
        let mut hold = Vec::new();
        let g = lock(&self.inner);
        self.evict_one(&g, None, &mut hold);
        drop(g);
        drop(hold);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits(max: usize, per: usize, reserve: usize) -> CrowdLimits {
        CrowdLimits {
            max_connections: max,
            per_client: per,
            reserve,
            crowded_idle: Duration::ZERO,
        }
    }

    fn admit(r: &Arc<Registry>, ip: [u8; 4]) -> Option<Arc<ConnInfo>> {
        match r.admit(IpAddr::from(ip)) {
            Admission::Admit(c) => {
                c.started();
                Some(c)
            }
            Admission::Refuse => None,
        }
    }

    #[test]
    fn an_address_at_its_cap_loses_its_idlest_connection_or_is_refused() {
        let r = Registry::new(limits(100, 2, 0));
        let a = admit(&r, [10, 0, 0, 1]).unwrap();
        let b = admit(&r, [10, 0, 0, 1]).unwrap();
        let _busy = b.begin();
        // At the cap: `a` (idle) is told to close, the newcomer gets in.
        let c = admit(&r, [10, 0, 0, 1]).unwrap();
        assert!(a.evicting.load(Ordering::Relaxed));
        assert!(!b.evicting.load(Ordering::Relaxed), "busy: kept");
        assert_eq!(r.evicted.load(Ordering::Relaxed), 1);
        drop(a);
        // Another address is not affected by .1's cap.
        assert!(admit(&r, [10, 0, 0, 2]).is_some());
        let _busy_c = c.begin();
        // .1 at its cap with both busy: refused.
        assert!(admit(&r, [10, 0, 0, 1]).is_none(), "all busy: refused");
        assert_eq!(r.refused.load(Ordering::Relaxed), 1);
    }

    /// Connections dropped by their tasks while others are admitted near the cap: the last
    /// reference of a connection may then be the one an eviction scan upgraded, and its
    /// `Drop` takes the registry's lock. Dropped under that lock, it deadlocked (both of a
    /// server's workers hung in `ConnInfo::drop`, seen once in a fresh-clone CI run of
    /// `rel4_exhaustion`); with the drop under the lock this test hung (60 s deadline).
    #[test]
    fn connections_dropped_during_an_eviction_scan_never_deadlock_the_registry() {
        let r = Registry::new(limits(8, 100, 1));
        let done = Arc::new(AtomicU64::new(0));
        let workers: Vec<_> = (0..4u8)
            .map(|t| {
                let (r, done) = (r.clone(), done.clone());
                std::thread::spawn(move || {
                    let mut mine = std::collections::VecDeque::new();
                    for i in 0..20_000u32 {
                        if let Some(c) = admit(&r, [10, 1, t, (i % 200) as u8]) {
                            mine.push_back(c);
                        }
                        if mine.len() > 3 {
                            mine.pop_front();
                        }
                    }
                    done.fetch_add(1, Ordering::Relaxed);
                })
            })
            .collect();
        let deadline = Instant::now() + Duration::from_secs(60);
        while done.load(Ordering::Relaxed) < 4 {
            assert!(
                Instant::now() < deadline,
                "the registry deadlocked: {} of 4 workers finished",
                done.load(Ordering::Relaxed)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        for w in workers {
            w.join().unwrap();
        }
        assert!(lock(&r.inner).conns.is_empty(), "every connection left");
    }

    #[test]
    fn near_the_cap_new_connections_are_reserved_and_close_an_idle_one() {
        let r = Registry::new(limits(16, 100, 2));
        let mut held: Vec<_> = (0..14).map(|i| admit(&r, [10, 0, 1, i]).unwrap()).collect();
        assert!(held.iter().all(|c| !c.reserved));
        let _busy: Vec<_> = held[1..].iter().map(|c| c.begin()).collect();
        let n = admit(&r, [10, 0, 2, 1]).unwrap();
        assert!(n.reserved);
        assert!(
            held[0].evicting.load(Ordering::Relaxed),
            "the idle one goes"
        );
        held.clear();
        // A tiny cap has no reserve.
        let tiny = Registry::new(limits(4, 100, 16));
        let v: Vec<_> = (0..6)
            .map(|i| admit(&tiny, [10, 0, 3, i]).unwrap())
            .collect();
        assert!(v.iter().all(|c| !c.reserved));
    }
}
