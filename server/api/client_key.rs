//! Who a request comes from, for every per-client limit (connections, sessions, command budgets,
//! failed tokens, anonymous work): the peer's network, never a label the client chose.
//!
//! An attacker picks its own source address within what it controls, so the key is the part it
//! cannot vary cheaply: all of 127.0.0.0/8 is one machine (this one: any local program can bind
//! 127.0.0.2), an IPv6 peer is its /64 (the smallest prefix a site is given; a host picks the
//! rest at will), an IPv4-mapped IPv6 address is the IPv4 address it carries.

use std::net::{IpAddr, Ipv4Addr, Ipv6Addr};

/// A peer's network as the limits count it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ClientKey {
    /// This machine: 127.0.0.0/8 and ::1.
    Loopback,
    V4(Ipv4Addr),
    /// The first 64 bits of the address.
    V6Prefix(u64),
    /// A request from inside the process (a test's `oneshot`), without a peer address.
    InProcess,
}

impl ClientKey {
    pub fn of(address: Option<IpAddr>) -> ClientKey {
        match address {
            None => ClientKey::InProcess,
            Some(IpAddr::V4(a)) => v4(a),
            Some(IpAddr::V6(a)) => match a.to_ipv4_mapped() {
                Some(mapped) => v4(mapped),
                None if a == Ipv6Addr::LOCALHOST => ClientKey::Loopback,
                None => ClientKey::V6Prefix((u128::from(a) >> 64) as u64),
            },
        }
    }
}

fn v4(a: Ipv4Addr) -> ClientKey {
    if a.is_loopback() {
        ClientKey::Loopback
    } else {
        ClientKey::V4(a)
    }
}

impl std::fmt::Display for ClientKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ClientKey::Loopback => f.write_str("this machine (127.0.0.0/8)"),
            ClientKey::V4(a) => write!(f, "{a}"),
            ClientKey::V6Prefix(p) => {
                let a = Ipv6Addr::from(u128::from(*p) << 64);
                write!(f, "{a}/64")
            }
            ClientKey::InProcess => f.write_str("this process"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn key(s: &str) -> ClientKey {
        ClientKey::of(Some(s.parse().unwrap()))
    }

    #[test]
    fn loopback_is_one_machine_and_ipv6_counts_by_its_64_bit_prefix() {
        assert_eq!(key("127.0.0.1"), ClientKey::Loopback);
        assert_eq!(key("127.3.2.1"), ClientKey::Loopback);
        assert_eq!(key("::1"), ClientKey::Loopback);
        assert_eq!(key("::ffff:127.0.0.5"), ClientKey::Loopback);
        assert_eq!(key("::ffff:10.1.2.3"), key("10.1.2.3"));
        assert_ne!(key("10.1.2.3"), key("10.1.2.4"));
        assert_eq!(key("2001:db8:1:2::1"), key("2001:db8:1:2:ffff::9"));
        assert_ne!(key("2001:db8:1:2::1"), key("2001:db8:1:3::1"));
        assert_eq!(key("2001:db8:1:2::1").to_string(), "2001:db8:1:2::/64");
        assert_eq!(ClientKey::of(None), ClientKey::InProcess);
    }
}
