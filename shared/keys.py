"""The key space of the fleet (docs/wire.md): fleet/<customer>/<machine>/<leaf> for a
machine's messages, fleet/collector/<name>/... for a collector's own faces. Re-exported
by shared.wire as ``wire.keys``."""

from __future__ import annotations

from shared.errors import WireError

__all__ = ["keys"]


class keys:  # noqa: N801  (a namespace)
    """The key space (docs/wire.md)."""

    #: the first chunk of every key
    ROOT = "fleet"

    @staticmethod
    def machine(customer: str, machine: str) -> str:
        from shared.ids import check_id
        check_id(customer, "customer")
        check_id(machine, "machine id")
        return f"{keys.ROOT}/{customer}/{machine}"

    @staticmethod
    def ingest(customer: str, machine: str) -> str:
        return keys.machine(customer, machine) + "/ingest"

    @staticmethod
    def hello(customer: str, machine: str) -> str:
        return keys.machine(customer, machine) + "/hello"

    @staticmethod
    def status(customer: str, machine: str) -> str:
        return keys.machine(customer, machine) + "/status"

    @staticmethod
    def cycle(customer: str, machine: str) -> str:
        return keys.machine(customer, machine) + "/cycle"

    @staticmethod
    def alive(customer: str, machine: str) -> str:
        return keys.machine(customer, machine) + "/alive"

    @staticmethod
    def every_machine(customer: str, leaf: str) -> str:
        """The key expression of ``leaf`` of every machine of ``customer`` ("*": of every
        customer)."""
        return f"{keys.ROOT}/{customer}/*/{leaf}"

    @staticmethod
    def concrete(key: str) -> bool:
        """Whether ``key`` names one key, not a key expression: no chunk wildcard
        (``*``, ``**``) and no sub-chunk wildcard (``$*``). A face acts only on concrete
        keys: a wildcard the access control lets through (``t$*`` lies inside an allowed
        ``*``) must not choose a tenant, a machine or a rate-limit bucket."""
        return "*" not in key and "$" not in key

    @staticmethod
    def parse(key: str) -> tuple[str, str, str]:
        """fleet/<customer>/<machine>/<leaf> -> (customer, machine, leaf); a key
        expression with a wildcard is refused."""
        if not keys.concrete(str(key)):
            raise WireError(f"key {str(key)[:200]!r} holds a wildcard; only concrete "
                            "keys are served")
        parts = str(key).split("/")
        if len(parts) != 4 or parts[0] != keys.ROOT:
            raise WireError(f"key {key!r} is not fleet/<customer>/<machine>/<leaf>")
        return parts[1], parts[2], parts[3]

    @staticmethod
    def collector_sql(name: str) -> str:
        return f"{keys.ROOT}/collector/{name}/sql"

    @staticmethod
    def collector_alive(name: str) -> str:
        return f"{keys.ROOT}/collector/{name}/alive"
