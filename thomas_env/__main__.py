from thomas_env.cli import entry

entry()
