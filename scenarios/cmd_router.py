"""`darwin router --listen tcp/127.0.0.1:7447`: a router-mode Zenoh session (there is no zenohd).

With `--credentials FILE` (a run's credentials, as `darwin up --credentials FILE` writes them) it
admits only that run's users and enforces the run's roles (proto.acl), as `darwin up`'s own router
does; `darwin up --connect` then joins it as the run's clock."""

from __future__ import annotations

import argparse

from proto import runtime


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="darwin router", description=__doc__)
    runtime.add_zenoh_args(parser, default_mode="router")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    args = parser.parse_args(argv)
    log = runtime.setup_logging(args.log_level, "router")
    try:
        opts = runtime.options_from_args(args)
    except ValueError as exc:
        print(f"darwin router: {exc}", flush=True)
        return 2
    stop = runtime.stop_on_signals()
    try:
        with runtime.open_session(opts):
            log.info("router listening on %s", ", ".join(opts.listen))
            roles = f" (roles of run {opts.acl.run} enforced)" if opts.acl is not None else ""
            print(f"router ready on {', '.join(opts.listen)}{roles}", flush=True)
            while not stop.wait(0.2):
                pass
    except Exception as exc:  # noqa: BLE001 - zenoh errors (e.g. port in use) end with one clear line
        print(f"darwin router: cannot run a router on {', '.join(opts.listen)}: {exc}", flush=True)
        return 2
    return 0
