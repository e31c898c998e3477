from peglab.cli import entry

entry()
