"""Execute a notebook with a real Jupyter kernel (nbclient, the ``python3`` kernel of this
interpreter) and return it with its outputs; a failing cell raises with its traceback."""

import os
import pathlib

NOTEBOOKS = pathlib.Path(__file__).parent.parent / "notebooks"


def run_notebook(name: str, cwd, env: dict | None = None, timeout: int = 600):
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    saved = {k: os.environ.get(k) for k in (env or {})}
    os.environ.update(env or {})  # the kernel inherits this process's environment
    try:
        NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}).execute()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return nb


def text_output(nb) -> str:
    """The stream and plain-text outputs of every code cell, concatenated."""
    out = []
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            if o.get("output_type") == "stream":
                out.append(o["text"])
            elif "data" in o and "text/plain" in o["data"]:
                out.append(o["data"]["text/plain"])
    return "".join(out)
