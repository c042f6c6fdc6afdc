import os
import sys

from .commands.cli import main

code = main()
# Every file is written and closed by now: skip the interpreter's teardown, which with torch
# loaded takes longer than generating a minute of speech's motion (docs/reports/SPEED.md).
sys.stdout.flush()
sys.stderr.flush()
os._exit(code if isinstance(code, int) else 1 if code else 0)
