"""``python -m wvn_plugins.runtime.study THREADS``: a worker process of the process pool (`pool.serve`)."""

import sys

from .pool import serve

if __name__ == "__main__":
    serve(int(sys.argv[1]))
