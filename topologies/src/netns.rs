//! Separate network hosts on one machine, for fault tests and `dmcm bench faults`: each
//! host is a network namespace with one veth link to a bridge in a "switch" namespace,
//! on a private /24 that exists only inside these namespaces (nothing reaches them from
//! the machine's own network, nor they it). A host's link can be cut and restored, or
//! throttled, while its processes run. Needs root (CI is); `Hosts::new` says why not
//! where namespaces cannot be made.

use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

static NEXT: AtomicU32 = AtomicU32::new(0);

#[derive(Debug, thiserror::Error)]
pub enum NetnsError {
    #[error("`{command}` failed: {reason}")]
    Command { command: String, reason: String },
    #[error("no host `{0}` among these namespaces")]
    NoHost(String),
}

/// The namespaces of one test or bench case, removed when dropped.
pub struct Hosts {
    prefix: String,
    names: Vec<String>,
    /// The /24's first three octets (a distinct one per `Hosts` of the process).
    net: String,
}

fn run(program: &str, args: &[&str]) -> Result<(), NetnsError> {
    let command = format!("{program} {}", args.join(" "));
    let out = Command::new(program)
        .args(args)
        .output()
        .map_err(|e| NetnsError::Command { command: command.clone(), reason: e.to_string() })?;
    if out.status.success() {
        Ok(())
    } else {
        Err(NetnsError::Command { command, reason: String::from_utf8_lossy(&out.stderr).trim().to_string() })
    }
}

fn ip(args: &[&str]) -> Result<(), NetnsError> {
    run("ip", args)
}

impl Hosts {
    /// Hosts with these names, joined by a switch; an error (not root, no `ip`) where
    /// namespaces cannot be made here, with whatever was made removed again.
    pub fn new(names: &[&str]) -> Result<Hosts, NetnsError> {
        let n = NEXT.fetch_add(1, Ordering::SeqCst);
        let id = std::process::id() % 10_000;
        let hosts = Hosts {
            prefix: format!("dm{id}x{n}"),
            names: names.iter().map(|s| s.to_string()).collect(),
            net: format!("10.{}.{}", 200 + (id % 50), n % 250),
        };
        hosts.build()?;
        Ok(hosts)
    }

    fn ns(&self, host: &str) -> String {
        format!("{}-{host}", self.prefix)
    }

    fn switch(&self) -> String {
        format!("{}-sw", self.prefix)
    }

    /// The switch side of a host's link (interface names are at most 15 bytes).
    fn port(&self, host: &str) -> Result<String, NetnsError> {
        Ok(format!("{}p{}", self.prefix, self.index(host)?))
    }

    fn index(&self, host: &str) -> Result<usize, NetnsError> {
        self.names.iter().position(|h| h == host).ok_or_else(|| NetnsError::NoHost(host.to_string()))
    }

    fn build(&self) -> Result<(), NetnsError> {
        let sw = self.switch();
        ip(&["netns", "add", &sw])?;
        ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &sw, "link", "set", "br0", "up"])?;
        for h in &self.names {
            let (ns, port, addr) = (self.ns(h), self.port(h)?, format!("{}/24", self.addr(h)?));
            ip(&["netns", "add", &ns])?;
            ip(&["-n", &sw, "link", "add", &port, "type", "veth", "peer", "name", "eth0", "netns", &ns])?;
            ip(&["-n", &sw, "link", "set", &port, "master", "br0", "up"])?;
            ip(&["-n", &ns, "addr", "add", &addr, "dev", "eth0"])?;
            ip(&["-n", &ns, "link", "set", "eth0", "up"])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        }
        Ok(())
    }

    /// The host's address on the private /24.
    pub fn addr(&self, host: &str) -> Result<String, NetnsError> {
        Ok(format!("{}.{}", self.net, self.index(host)? + 1))
    }

    /// `program` to be run inside the host's namespace (`ip netns exec` execs it, so the
    /// child's pid is the program's).
    pub fn command(&self, host: &str, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns(host)]).arg(program);
        c
    }

    /// Cuts the host's link at the switch (its packets go nowhere; its sockets stay).
    pub fn cut(&self, host: &str) -> Result<(), NetnsError> {
        ip(&["-n", &self.switch(), "link", "set", &self.port(host)?, "down"])
    }

    pub fn restore(&self, host: &str) -> Result<(), NetnsError> {
        ip(&["-n", &self.switch(), "link", "set", &self.port(host)?, "up"])
    }

    /// Throttles what the host sends to `mbit` Mbit/s (tc's token bucket), or lifts it.
    pub fn throttle(&self, host: &str, mbit: Option<u32>) -> Result<(), NetnsError> {
        self.index(host)?;
        let ns = self.ns(host);
        let mut args = vec!["netns", "exec", &ns, "tc", "qdisc"];
        let rate = mbit.map(|m| format!("{m}mbit"));
        match &rate {
            Some(r) => {
                args.extend(["replace", "dev", "eth0", "root", "tbf", "rate", r, "burst", "64kb", "latency", "400ms"])
            }
            None => args.extend(["del", "dev", "eth0", "root"]),
        }
        ip(&args[..])
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for h in &self.names {
            let _ = ip(&["netns", "del", &self.ns(h)]);
        }
        let _ = ip(&["netns", "del", &self.switch()]);
    }
}
