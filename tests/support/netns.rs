//! Separate network hosts for fault tests (`dmcm::netns`), skipped with a message where
//! namespaces cannot be made (not root).

pub struct Hosts(dmcm::netns::Hosts);

impl Hosts {
    /// `None`, after saying why, where namespaces cannot be made here.
    pub fn new(names: &[&str]) -> Option<Hosts> {
        match dmcm::netns::Hosts::new(names) {
            Ok(h) => Some(Hosts(h)),
            Err(e) => {
                eprintln!("SKIPPED: network namespaces cannot be made here ({e}); run as root to test link faults");
                None
            }
        }
    }

    pub fn addr(&self, host: &str) -> String {
        self.0.addr(host).unwrap()
    }

    pub fn command(&self, host: &str, program: &std::path::Path) -> std::process::Command {
        self.0.command(host, program)
    }

    pub fn cut(&self, host: &str) {
        self.0.cut(host).unwrap()
    }

    pub fn restore(&self, host: &str) {
        self.0.restore(host).unwrap()
    }

    pub fn throttle(&self, host: &str, mbit: Option<u32>) {
        self.0.throttle(host, mbit).unwrap()
    }
}
