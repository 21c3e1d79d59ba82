"""Send a job's messages to its log file.

Workflow scripts wrap their work in :func:`logged` so that warnings, progress and
the traceback of a failure land in the rule's log, and the failure still reaches
Snakemake (the exception is re-raised).
"""

import contextlib
import logging
import sys
import traceback
from pathlib import Path


@contextlib.contextmanager
def logged(path):
    """Log to ``path`` (overwritten) while the body runs; log and re-raise errors.

    Parameters
    ----------
    path : str or os.PathLike
        The log file. Its folder is created if missing.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8") as fh:
        handler = logging.StreamHandler(fh)
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        root = logging.getLogger()
        root.addHandler(handler)
        root.setLevel(logging.INFO)
        logging.captureWarnings(True)
        try:
            yield logging.getLogger("lipsync")
        except BaseException as exc:
            fh.write("".join(traceback.format_exception(exc)))
            fh.flush()
            print(f"lipsync: {exc}", file=sys.stderr)
            raise
        finally:
            root.removeHandler(handler)
            logging.captureWarnings(False)
