"""Two hosts, one graph: TLS over TCP for DDS between hosts, shared memory within one (docs/network.md).

ROS-free. ``pki`` makes the lab CA and host certificates, ``profile`` the Fast DDS XML and OpenSSL
configuration, ``env`` the environment of every process, ``check`` and ``guard`` the fail-closed checks.
"""


class NetError(Exception):
    """The secured network cannot be used as asked: one line of error, nothing runs (exit 2).

    Not a RuntimeError on purpose: callers that catch and go on with runtime errors must not swallow it.
    """
