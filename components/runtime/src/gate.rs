//! The gate in front of a peer's machine: one thread at a time handles its
//! inputs, in arrival order, and no zenoh callback ever waits for it.
//!
//! Whichever thread finds the gate free takes it and handles its input; an
//! input that arrives while the gate is held (from another thread, or from
//! the holder itself: zenoh calls a subscriber on the same session inside
//! the `put` that reaches it) waits in the inbox, and the holder handles it
//! before letting go. So peers that share one session (`dtp arm`) can
//! publish to each other from inside their own handling without deadlock,
//! and a peer alone on its session behaves as with a plain lock: every input
//! is handled, with its actions performed, before the next one.
//!
//! No zenoh here: the zenoh shell (`dtp_peer::shell`) puts its driver behind a gate;
//! the tests below drive one with plain threads.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};

/// What a gate holds: it handles one input at a time.
pub trait Inputs {
    type Input;
    fn input(&mut self, input: Self::Input);
}

/// `T` behind a gate.
pub struct Gated<T: Inputs> {
    gate: Mutex<State<T::Input>>,
    /// Signalled when the gate is let go while someone waits for it.
    freed: Condvar,
    inner: Mutex<T>,
}

struct State<I> {
    held: bool,
    waiting: usize,
    inbox: VecDeque<I>,
    /// Inputs that ever went through the inbox.
    queued: u64,
}

/// Lets the gate go when dropped, once the inbox is empty (handling what
/// waits there first). Also while a panic unwinds: `T` is then poisoned and
/// what waits is dropped, never piled up.
struct Holding<'a, T: Inputs>(&'a Gated<T>);

impl<T: Inputs> Drop for Holding<'_, T> {
    fn drop(&mut self) {
        loop {
            let next = {
                let Ok(mut g) = self.0.gate.lock() else {
                    return;
                };
                match g.inbox.pop_front() {
                    Some(i) => i,
                    None => {
                        g.held = false;
                        if g.waiting > 0 {
                            self.0.freed.notify_one();
                        }
                        return;
                    }
                }
            };
            // Should this input panic, the unwinding drops `again`, which
            // drains the rest (dropped: `T` is poisoned) and frees the gate.
            let again = Holding(self.0);
            if let Ok(mut t) = self.0.inner.lock() {
                t.input(next);
            }
            std::mem::forget(again);
        }
    }
}

impl<T: Inputs> Gated<T> {
    /// `inner` behind a gate whose inbox holds `capacity` inputs before it
    /// grows.
    pub fn new(inner: T, capacity: usize) -> Self {
        Gated {
            gate: Mutex::new(State {
                held: false,
                waiting: 0,
                inbox: VecDeque::with_capacity(capacity),
                queued: 0,
            }),
            freed: Condvar::new(),
            inner: Mutex::new(inner),
        }
    }

    /// From a callback: handles `input` now if the gate is free, else leaves
    /// it to the holder. Never waits for the holder.
    pub fn deliver(&self, input: T::Input) {
        {
            let Ok(mut g) = self.gate.lock() else { return };
            if g.held {
                g.inbox.push_back(input);
                g.queued += 1;
                return;
            }
            g.held = true;
        }
        let _holding = Holding(self);
        if let Ok(mut t) = self.inner.lock() {
            t.input(input);
        }
    }

    /// From a thread that is not inside this gate's handling (start-up, a
    /// timer, a poller): waits for the gate, runs `f`, then lets go (after
    /// what came meanwhile). `None` once `T` is poisoned by a panic.
    pub fn exclusive<R>(&self, f: impl FnOnce(&mut T) -> R) -> Option<R> {
        {
            let mut g = self.gate.lock().ok()?;
            g.waiting += 1;
            while g.held {
                g = self.freed.wait(g).ok()?;
            }
            g.waiting -= 1;
            g.held = true;
        }
        let _holding = Holding(self);
        let mut t = self.inner.lock().ok()?;
        Some(f(&mut t))
    }

    /// Reads `T` without taking the gate (`None` once poisoned).
    pub fn peek<R>(&self, f: impl FnOnce(&T) -> R) -> Option<R> {
        self.inner.lock().ok().map(|t| f(&t))
    }

    /// Inputs waiting in the inbox, and all that ever went through it.
    pub fn inbox(&self) -> (usize, u64) {
        self.gate
            .lock()
            .map_or((0, 0), |g| (g.inbox.len(), g.queued))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    use std::sync::{Arc, OnceLock, Weak};

    /// Records its inputs; while handling one it may deliver more to
    /// itself or to a partner gate (as a peer's put reaches another peer's
    /// subscriber on the same session), and it checks that no two
    /// handlings ever overlap.
    struct Peer {
        seen: Vec<(usize, u32)>,
        busy: Arc<AtomicBool>,
        overlaps: Arc<AtomicUsize>,
        me: Arc<OnceLock<Weak<Gated<Peer>>>>,
        partner: Arc<OnceLock<Weak<Gated<Peer>>>>,
        panic_on: Option<u32>,
    }

    /// (source, value): value > 0 hands value − 1 on (to itself for source
    /// 0, to the partner for source 1).
    impl Inputs for Peer {
        type Input = (usize, u32);
        fn input(&mut self, (src, v): (usize, u32)) {
            if self.busy.swap(true, Ordering::SeqCst) {
                self.overlaps.fetch_add(1, Ordering::SeqCst);
            }
            self.seen.push((src, v));
            if self.panic_on == Some(v) {
                self.busy.store(false, Ordering::SeqCst);
                panic!("the machine panicked");
            }
            if v > 0 {
                let to = if src == 0 { &self.me } else { &self.partner };
                if let Some(g) = to.get().and_then(Weak::upgrade) {
                    g.deliver((src, v - 1));
                }
            }
            self.busy.store(false, Ordering::SeqCst);
        }
    }

    fn peer() -> Arc<Gated<Peer>> {
        let me = Arc::new(OnceLock::new());
        let g = Arc::new(Gated::new(
            Peer {
                seen: Vec::new(),
                busy: Arc::default(),
                overlaps: Arc::default(),
                me: me.clone(),
                partner: Arc::new(OnceLock::new()),
                panic_on: None,
            },
            4,
        ));
        me.set(Arc::downgrade(&g)).unwrap();
        g
    }

    fn seen(g: &Gated<Peer>) -> Vec<(usize, u32)> {
        g.peek(|p| p.seen.clone()).unwrap()
    }

    fn overlaps(g: &Gated<Peer>) -> usize {
        g.peek(|p| p.overlaps.load(Ordering::SeqCst)).unwrap()
    }

    /// A delivery from inside the handling (a subscriber on the same
    /// session) neither deadlocks nor nests: it is handled after the
    /// current input, in order.
    #[test]
    fn an_input_delivered_while_handling_is_handled_next_not_nested() {
        let g = peer();
        g.deliver((0, 3));
        assert_eq!(seen(&g), vec![(0, 3), (0, 2), (0, 1), (0, 0)]);
        assert_eq!(overlaps(&g), 0);
        assert_eq!(g.inbox().0, 0);
        // The gate is free again: the next delivery is handled at once.
        g.deliver((0, 0));
        assert_eq!(seen(&g).len(), 5);
    }

    /// Two gates handing inputs to each other from inside their handling
    /// (the sim's joint state reaching the controller, whose torque reaches
    /// the sim, all inside one put), from two threads at once: every input
    /// is handled exactly once, no handling overlaps, nothing is left.
    #[test]
    fn two_gates_handing_over_to_each_other_from_two_threads_neither_deadlock_nor_lose() {
        let (a, b) = (peer(), peer());
        a.peek(|p| p.partner.set(Arc::downgrade(&b)).unwrap());
        b.peek(|p| p.partner.set(Arc::downgrade(&a)).unwrap());
        let rounds = 2_000;
        let ta = {
            let a = a.clone();
            std::thread::spawn(move || {
                for _ in 0..rounds {
                    a.deliver((1, 5));
                }
            })
        };
        let tb = {
            let b = b.clone();
            std::thread::spawn(move || {
                for _ in 0..rounds {
                    b.deliver((1, 5));
                }
            })
        };
        ta.join().unwrap();
        tb.join().unwrap();
        // Each chain 5 → 0 alternates: 3 inputs on the gate it starts at,
        // 3 on the other.
        assert_eq!(seen(&a).len(), 6 * rounds);
        assert_eq!(seen(&b).len(), 6 * rounds);
        assert_eq!((overlaps(&a), overlaps(&b)), (0, 0));
        assert_eq!((a.inbox().0, b.inbox().0), (0, 0));
    }

    /// Callbacks on several threads and a timer thread (`exclusive`): each
    /// thread's inputs are handled in the order it delivered them, none is
    /// lost, and no handling overlaps.
    #[test]
    fn concurrent_callbacks_and_a_timer_keep_each_sources_order() {
        let g = peer();
        let n = 20_000u32;
        let delivered = Arc::new(AtomicUsize::new(0));
        let start = Arc::new(std::sync::Barrier::new(4));
        let threads: Vec<_> = (2..5)
            .map(|src| {
                let (g, start, delivered) = (g.clone(), start.clone(), delivered.clone());
                std::thread::spawn(move || {
                    start.wait();
                    for v in 0..n {
                        // Source ≥ 2 hands on to the partner, which these
                        // peers do not have: no chains here.
                        g.deliver((src, 1_000 + v));
                        delivered.fetch_add(1, Ordering::SeqCst);
                    }
                })
            })
            .collect();
        // The first tick holds the gate until the callbacks have delivered
        // some inputs (they never wait for it): those go through the inbox.
        let first = g.exclusive(|p| {
            start.wait();
            let since = std::time::Instant::now();
            while delivered.load(Ordering::SeqCst) < 300 {
                assert!(since.elapsed().as_secs() < 30, "the callbacks waited");
                std::thread::yield_now();
            }
            p.seen.push((9, 0));
        });
        assert!(first.is_some());
        let mut ticks = 1;
        for _ in 1..2_000 {
            if g.exclusive(|p| p.seen.push((9, 0))).is_some() {
                ticks += 1;
            }
        }
        for t in threads {
            t.join().unwrap();
        }
        let s = seen(&g);
        assert_eq!(ticks, 2_000);
        assert_eq!(s.len(), 3 * n as usize + 2_000);
        for src in 2..5 {
            let mine: Vec<u32> = s.iter().filter(|x| x.0 == src).map(|x| x.1).collect();
            assert_eq!(mine, (1_000..1_000 + n).collect::<Vec<_>>(), "source {src}");
        }
        assert_eq!(overlaps(&g), 0);
        let (left, queued) = g.inbox();
        assert_eq!(left, 0);
        assert!(queued >= 300, "only {queued} inputs ever waited");
    }

    /// A machine that panics leaves the gate free and poisoned: later
    /// inputs are dropped rather than piled up, `exclusive` says `None`,
    /// and nobody hangs.
    #[test]
    fn after_a_panic_inputs_are_dropped_and_nobody_hangs() {
        // The panic in the input delivered, then in one handled from the
        // inbox.
        for (first, panic_on) in [(0, 0), (2, 1)] {
            let g = peer();
            g.exclusive(|p| p.panic_on = Some(panic_on)).unwrap();
            let g2 = g.clone();
            let r = std::thread::spawn(move || g2.deliver((0, first))).join();
            assert!(r.is_err(), "the handler panicked");
            for _ in 0..100 {
                g.deliver((0, 0));
            }
            assert_eq!(g.inbox().0, 0, "panic at {panic_on}");
            assert!(g.exclusive(|_| ()).is_none());
            assert!(g.peek(|_| ()).is_none());
        }
    }
}
