"""``jaxsoft planner [CONFIG]``: the interactive viser planner in the browser (``app``)."""

from __future__ import annotations

from jaxsoft.cli.options import add_cache_dir
from jaxsoft.validate import int_arg


def register(sub):
    p = sub.add_parser(
        "planner", help="interactive planner in the browser: edit a task, optimise it live, play the result",
        description="Serve the interactive viser planner: load a task config (a file or a shipped config's "
                    "name), edit it, optimise it live, inspect the workspace tables, play the planned joint "
                    "paths, save the config and result.json. Binds to 127.0.0.1 by default; on a remote "
                    "machine, open an SSH tunnel (ssh -L PORT:127.0.0.1:PORT HOST) and browse to the printed URL.")
    p.add_argument("config", nargs="?", help="task config (TOML) or the name of a shipped config, "
                                             "e.g. exp1_kaa_baxter (default: none, pick one in the page)")
    p.add_argument("--port", type=int_arg(0, 65535), default=8080, help="port (default 8080; 0 = any free port); "
                                                          "the URL printed has the port actually used")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to bind (default 127.0.0.1, this machine only; 0.0.0.0 exposes it to the network)")
    add_cache_dir(p)
    p.add_argument("--state-file", metavar="FILE",
                   help="write what the planner shows (task, progress, score, joint state) as JSON to FILE after "
                        "every change, for scripts and tests")
    p.set_defaults(func=run)


def run(args) -> int:
    from jaxsoft.errors import ConfigError

    if not 0 <= args.port <= 65535:
        raise ConfigError("--port", "P", f"must be in 0..65535, got {args.port}")
    from app.planner import serve

    planner = serve(args.config, host=args.host, port=args.port, state_file=args.state_file,
                    cache_dir=args.cache_dir, announce=lambda line: print(line, flush=True))
    try:
        planner.serve_forever()
    except KeyboardInterrupt:
        print("jaxsoft planner: stopped", flush=True)
    return 0
