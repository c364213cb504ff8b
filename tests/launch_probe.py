"""A program for tests/test_launch.py, run as `python -m launch_probe [--exit N] [--crash] [--wait]`: prints its
argv, working directory and LAUNCH_PROBE from its environment, then exits as asked."""

import os
import sys
import time

if __name__ == "__main__":
    print(f"argv={sys.argv[1:]} cwd={os.getcwd()} probe={os.environ.get('LAUNCH_PROBE')}", flush=True)
    if "--crash" in sys.argv:
        raise RuntimeError("probe crashed on purpose")
    if "--wait" in sys.argv:                  # until a signal ends it: the test's deadline bounds the wait
        print("waiting", flush=True)
        while True:
            time.sleep(0.05)
    sys.exit(int(sys.argv[sys.argv.index("--exit") + 1]) if "--exit" in sys.argv else 0)
