"""`airdamper net ca|issue|check`: the lab CA, host certificates, and a check of this host's secured setup.

``net ca DIR`` writes DIR/ca.pem and DIR/ca.key; ``net issue DIR NAME`` writes DIR/NAME.pem and
DIR/NAME.key (0600). With ``AIRDAMPER_NET=DIR/NAME`` (and on connecting hosts ``AIRDAMPER_PEERS``) every
process the project starts uses TLS over TCP between hosts (docs/network.md). ``net check`` validates this
host's identity, prints the generated profile and, on a connecting host, handshakes with each peer port.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def add_net_arguments(parser: argparse.ArgumentParser) -> None:
    """--net DIR/NAME and --peers ADDR[,ADDR...]: the flags for AIRDAMPER_NET and AIRDAMPER_PEERS."""
    parser.add_argument(
        "--net",
        metavar="DIR/NAME",
        default=None,
        help="secured multi-host DDS with this host certificate (sets AIRDAMPER_NET; docs/network.md)",
    )
    parser.add_argument(
        "--peers",
        metavar="ADDR[:PORT][,...]",
        default=None,
        help="hosts to connect to over TLS (sets AIRDAMPER_PEERS; without it this host listens)",
    )


def apply_net_arguments(args: argparse.Namespace) -> None:
    """Flags win over the environment; every process started afterwards inherits them."""
    if getattr(args, "net", None):
        os.environ["AIRDAMPER_NET"] = args.net
    if getattr(args, "peers", None):
        os.environ["AIRDAMPER_PEERS"] = args.peers


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = sub.add_parser("ca", help="create the lab CA: DIR/ca.pem (public) and DIR/ca.key (secret)")
    p.add_argument("dir", type=Path)
    p.add_argument("--days", type=int, default=3650, help="validity in days (3650)")
    p = sub.add_parser("issue", help="issue a host certificate: DIR/NAME.pem and DIR/NAME.key")
    p.add_argument("dir", type=Path)
    p.add_argument("name")
    p.add_argument("--days", type=int, default=365, help="validity in days (365)")
    p = sub.add_parser("check", help="check this host's identity and profile; handshake with the peers")
    add_net_arguments(p)
    p.add_argument("--node", default=None, help="show the profile of this graph node (its listening port)")


def run(args: argparse.Namespace) -> int:
    from airdamper_rig.net import NetError
    from airdamper_rig.net.pki import PkiError

    try:
        if args.action == "ca":
            return _ca(args)
        if args.action == "issue":
            return _issue(args)
        return _check(args)
    except (PkiError, NetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _ca(args: argparse.Namespace) -> int:
    from airdamper_rig.net.pki import PkiError, create_ca

    if args.days < 1:
        raise PkiError(f"--days must be >= 1, got {args.days}")
    ca_pem = create_ca(args.dir, days=args.days)
    print(f"lab CA: {ca_pem} (give it to every host), {ca_pem.with_suffix('.key')} (keep it secret)")
    return 0


def _issue(args: argparse.Namespace) -> int:
    from airdamper_rig.net.pki import check_identity, issue_host

    identity = issue_host(args.dir, args.name, days=args.days)
    cert = check_identity(identity)
    print(
        f"host {args.name}: {identity.cert_pem}, {identity.key_pem} (0600), "
        f"valid until {cert.not_valid_after_utc:%Y-%m-%d} UTC; use AIRDAMPER_NET={args.dir / args.name}"
    )
    return 0


def _check(args: argparse.Namespace) -> int:
    from airdamper_rig.net import NetError
    from airdamper_rig.net.check import probe_tls
    from airdamper_rig.net.env import NODE_PORT_SLOTS, apply_net_environment, net_config
    from airdamper_rig.net.pki import check_identity

    apply_net_arguments(args)
    env = dict(os.environ)
    config = net_config(env)
    if config is None:
        raise NetError("AIRDAMPER_NET is not set (or give --net DIR/NAME): this host runs plain DDS")
    apply_net_environment(env, args.node)
    cert = check_identity(config.identity)
    print(f"identity {config.identity.name}: valid until {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC")
    print(f"profile: {env['FASTRTPS_DEFAULT_PROFILES_FILE']}")
    print(f"openssl: {env['OPENSSL_CONF']}")
    if config.listens:
        slots = ", ".join(f"{node} {config.base_port + i}" for i, node in enumerate(NODE_PORT_SLOTS))
        print(f"role: listening host; TCP port of each node: {slots}")
        return 0
    failures = 0
    for address, port in config.peer_ports():
        try:
            name = probe_tls(address, port, config.identity, config.identity.ca_pem, refusal_wait_s=1.0)
            print(f"peer {address}:{port}: TLS ok, certificate {name!r}, our certificate accepted")
        except NetError as exc:
            failures += 1
            print(f"peer {address}:{port}: {exc}")
    return 1 if failures == len(config.peer_ports()) else 0
