"""Faster Taichi kernel building (and launching, at the end): every process (each `tacsim` command, each
`generate --workers` worker) turns the project's kernels from Python source into Taichi IR again (the offline
cache keys on that IR, so it cannot skip this step), and two pieces of Taichi 1.7's Python frontend cost much of
it (profiled on the 2-core VM):

- `ASTTransformerContext.get_pos_info` formats a caret-underlined, text-wrapped source excerpt for every AST node
  (~25,000 per process) as debug info that only a kernel compile error would show: here it keeps the file, line,
  function and source line, without the caret drawing (`tacsim press`'s kernel IR build: 2.9 -> 2.1 s).
- `kernel_impl._inside_class` asks `inspect.getframeinfo` whether a decorated function sits in a class body;
  for a module-level function that frame is importlib's, whose frozen file name makes `inspect.getmodule` scan
  all of `sys.modules` (~2,000 with torch loaded) on every call: here it reads the frame's line directly (~0.6 s
  for the project's decorations; Taichi's own, made while `import taichi` runs, are before any patch).
Together ~1.5 s per process (`generate --workers 2`'s first chunk: 16.2 -> 14.6 s).

And one piece of every kernel launch: `has_pytorch()`, asked for each array argument, reads the environment and
runs `import torch` each time; its answer cannot change within a process, so it is asked once (a force-controlled
press on `mini`, ~26 launches: 28.2 -> 25.5 ms, interleaved in one process on the 2-core VM).

Import this module right after `import taichi` in a module that defines kernels; it patches once. If a Taichi
version lacks any of these functions, that one is left alone.
"""
import functools
import linecache
import sys

from taichi.lang import kernel_impl, util
from taichi.lang.ast import ast_transformer_utils


def _pos_info(self, node):
    """Where `node` is, for Taichi's debug info: file, line, function and the source line."""
    line = node.lineno + self.lineno_offset
    return f'File "{self.file}", line {line}, in {self.func.func.__name__}:\n{self.src[node.lineno - 1]}\n'


def _inside_class(level_of_class_stackframe):
    """Whether the decorator runs in a class body: the statement of the frame `level` up reads `class ...` or
    `@...data_oriented` (Taichi's own test, without inspect's module scan)."""
    try:
        frame = sys._getframe(level_of_class_stackframe)
        statement = linecache.getline(frame.f_code.co_filename, frame.f_lineno).strip()
    except ValueError:  # fewer frames than that
        return False
    return any(p.match(statement) for p in kernel_impl._KERNEL_CLASS_STACKFRAME_STMT_RES)


if not getattr(kernel_impl, "_tacsim_patched", False):
    if hasattr(ast_transformer_utils.ASTTransformerContext, "get_pos_info"):
        ast_transformer_utils.ASTTransformerContext.get_pos_info = _pos_info
    if hasattr(kernel_impl, "_inside_class") and hasattr(kernel_impl, "_KERNEL_CLASS_STACKFRAME_STMT_RES"):
        kernel_impl._inside_class = _inside_class
    if hasattr(kernel_impl, "has_pytorch") and hasattr(util, "has_pytorch"):
        kernel_impl.has_pytorch = util.has_pytorch = functools.cache(util.has_pytorch)
    kernel_impl._tacsim_patched = True
