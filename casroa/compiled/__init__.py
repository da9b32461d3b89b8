"""Generated C: the vectorised batch kernel (compiled at run time) and the exported sources."""

from casroa.c_library import CompileError as CompileError
from casroa.compiled.emit import UnsupportedExpression as UnsupportedExpression
from casroa.compiled.export import export_problem as export_problem
from casroa.compiled.simulator import CompiledBatchSimulator as CompiledBatchSimulator

__all__ = ["CompileError", "CompiledBatchSimulator", "UnsupportedExpression", "export_problem"]
