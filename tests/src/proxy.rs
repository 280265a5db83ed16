//! A small stream proxy for the network-fault tests: it accepts connections
//! on one endpoint (TCP or a Unix socket) and pipes each to a new connection
//! to another endpoint, optionally holding every chunk back for a fixed
//! one-way delay in each direction (the latency `tc netem` would add; it is
//! not available on the test machines).
//!
//! Unix sockets live in the file system, so they cross network namespaces:
//! a proxy running in one namespace (`netns_relay`, started with
//! `ip netns exec`) and one running in another, or in the test process, join
//! the two through a socket file.

use std::io::{self, Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::thread;
use std::time::{Duration, Instant};

/// Where a proxy listens or connects: `tcp:HOST:PORT` or `unix:PATH`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    Tcp(String),
    Unix(PathBuf),
}

impl Endpoint {
    pub fn parse(s: &str) -> Result<Endpoint, String> {
        if let Some(a) = s.strip_prefix("tcp:") {
            Ok(Endpoint::Tcp(a.to_string()))
        } else if let Some(p) = s.strip_prefix("unix:") {
            Ok(Endpoint::Unix(PathBuf::from(p)))
        } else {
            Err(format!("{s:?}: expected tcp:HOST:PORT or unix:PATH"))
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Tcp(a) => write!(f, "tcp:{a}"),
            Endpoint::Unix(p) => write!(f, "unix:{}", p.display()),
        }
    }
}

/// One side of a piped connection.
enum Conn {
    Tcp(TcpStream),
    Unix(UnixStream),
}

impl Conn {
    fn connect(ep: &Endpoint) -> io::Result<Conn> {
        match ep {
            Endpoint::Tcp(a) => {
                let s = TcpStream::connect(a)?;
                // Zenoh writes small messages; Nagle would add latency.
                s.set_nodelay(true)?;
                Ok(Conn::Tcp(s))
            }
            Endpoint::Unix(p) => Ok(Conn::Unix(UnixStream::connect(p)?)),
        }
    }

    fn try_clone(&self) -> io::Result<Conn> {
        Ok(match self {
            Conn::Tcp(s) => Conn::Tcp(s.try_clone()?),
            Conn::Unix(s) => Conn::Unix(s.try_clone()?),
        })
    }

    fn shutdown(&self, how: Shutdown) {
        let _ = match self {
            Conn::Tcp(s) => s.shutdown(how),
            Conn::Unix(s) => s.shutdown(how),
        };
    }
}

impl Read for Conn {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Conn::Tcp(s) => s.read(buf),
            Conn::Unix(s) => s.read(buf),
        }
    }
}

impl Write for Conn {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self {
            Conn::Tcp(s) => s.write(buf),
            Conn::Unix(s) => s.write(buf),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match self {
            Conn::Tcp(s) => s.flush(),
            Conn::Unix(s) => s.flush(),
        }
    }
}

enum Listener {
    Tcp(TcpListener),
    Unix(UnixListener),
}

impl Listener {
    fn accept(&self) -> io::Result<Conn> {
        match self {
            Listener::Tcp(l) => {
                let (s, _) = l.accept()?;
                s.set_nodelay(true)?;
                Ok(Conn::Tcp(s))
            }
            Listener::Unix(l) => Ok(Conn::Unix(l.accept()?.0)),
        }
    }
}

/// A running proxy; stops accepting when dropped (connections already piped
/// end when either side closes).
pub struct Proxy {
    /// The endpoint it listens on (a TCP port 0 replaced by the one bound).
    pub listen: Endpoint,
    stop: Arc<AtomicBool>,
}

impl Proxy {
    /// Listens on `listen` and pipes every connection to `connect`, each
    /// byte held back `delay` in each direction (in order: a fixed one-way
    /// latency, no reordering).
    pub fn start(listen: &Endpoint, connect: Endpoint, delay: Duration) -> io::Result<Proxy> {
        let (listener, bound) = match listen {
            Endpoint::Tcp(a) => {
                let l = TcpListener::bind(a)?;
                let bound = Endpoint::Tcp(l.local_addr()?.to_string());
                (Listener::Tcp(l), bound)
            }
            Endpoint::Unix(p) => {
                let _ = std::fs::remove_file(p);
                (Listener::Unix(UnixListener::bind(p)?), listen.clone())
            }
        };
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        thread::Builder::new()
            .name("proxy-accept".into())
            .spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    let Ok(a) = listener.accept() else {
                        thread::sleep(Duration::from_millis(10));
                        continue;
                    };
                    if flag.load(Ordering::Relaxed) {
                        break;
                    }
                    // The far side refusing (its peer not up yet) closes
                    // this side too; the client retries.
                    let Ok(b) = Conn::connect(&connect) else {
                        a.shutdown(Shutdown::Both);
                        continue;
                    };
                    let _ = splice(a, b, delay);
                }
            })?;
        Ok(Proxy {
            listen: bound,
            stop,
        })
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Wake the accepting thread.
        let _ = Conn::connect(&self.listen);
        if let Endpoint::Unix(p) = &self.listen {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Pipes `a` and `b` both ways, each in its own thread(s).
fn splice(a: Conn, b: Conn, delay: Duration) -> io::Result<()> {
    let (a2, b2) = (a.try_clone()?, b.try_clone()?);
    thread::Builder::new()
        .name("proxy-fwd".into())
        .spawn(move || pipe(a, b, delay))?;
    thread::Builder::new()
        .name("proxy-back".into())
        .spawn(move || pipe(b2, a2, delay))?;
    Ok(())
}

/// Copies `from` to `to` until either ends; with a delay, a reader thread
/// stamps each chunk with its due time and a writer sends it then.
fn pipe(mut from: Conn, to: Conn, delay: Duration) {
    let mut buf = vec![0u8; 64 * 1024];
    if delay.is_zero() {
        let mut to = to;
        while let Ok(n) = from.read(&mut buf) {
            if n == 0 || to.write_all(&buf[..n]).is_err() {
                break;
            }
        }
        to.shutdown(Shutdown::Write);
        from.shutdown(Shutdown::Read);
        return;
    }
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    let writer = thread::Builder::new()
        .name("proxy-delay".into())
        .spawn(move || {
            let mut to = to;
            for (due, chunk) in rx {
                let now = Instant::now();
                if due > now {
                    thread::sleep(due - now);
                }
                if to.write_all(&chunk).is_err() {
                    break;
                }
            }
            to.shutdown(Shutdown::Write);
        });
    while let Ok(n) = from.read(&mut buf) {
        if n == 0
            || tx
                .send((Instant::now() + delay, buf[..n].to_vec()))
                .is_err()
        {
            break;
        }
    }
    drop(tx);
    from.shutdown(Shutdown::Read);
    if let Ok(w) = writer {
        let _ = w.join();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An echo server behind a delaying proxy: the round trip takes at
    /// least twice the one-way delay, and the bytes arrive intact and in
    /// order.
    #[test]
    fn adds_the_delay_both_ways_and_keeps_the_bytes() -> Result<(), String> {
        let e = |x: io::Error| x.to_string();
        let echo = TcpListener::bind("127.0.0.1:0").map_err(e)?;
        let addr = echo.local_addr().map_err(e)?.to_string();
        thread::spawn(move || {
            if let Ok((mut s, _)) = echo.accept() {
                let mut buf = [0u8; 4096];
                while let Ok(n) = s.read(&mut buf) {
                    if n == 0 || s.write_all(&buf[..n]).is_err() {
                        break;
                    }
                }
            }
        });
        let delay = Duration::from_millis(20);
        let sock = std::env::temp_dir().join(format!("dtp-proxy-test-{}", std::process::id()));
        // tcp -> unix (delayed) -> tcp, as between two namespaces.
        let inner =
            Proxy::start(&Endpoint::Unix(sock), Endpoint::Tcp(addr), Duration::ZERO).map_err(e)?;
        let outer = Proxy::start(
            &Endpoint::Tcp("127.0.0.1:0".into()),
            inner.listen.clone(),
            delay,
        )
        .map_err(e)?;
        let Endpoint::Tcp(front) = &outer.listen else {
            return Err("tcp".into());
        };
        let mut c = TcpStream::connect(front).map_err(e)?;
        for round in 0..3u8 {
            let msg: Vec<u8> = (0..200).map(|i| i as u8 ^ round).collect();
            let t0 = Instant::now();
            c.write_all(&msg).map_err(e)?;
            let mut got = vec![0u8; msg.len()];
            c.read_exact(&mut got).map_err(e)?;
            let rtt = t0.elapsed();
            if got != msg {
                return Err(format!("round {round}: bytes changed"));
            }
            if rtt < 2 * delay {
                return Err(format!(
                    "round {round}: round trip {rtt:?} < {:?}",
                    2 * delay
                ));
            }
        }
        Ok(())
    }
}
