"""An S7-200 interpreter for STEP 7-Micro/WIN STL listings (awlsim-style layering).

- :mod:`.parser` — listing text → blocks, networks, instructions (line numbers kept);
- :mod:`.memory` — the memory areas I Q M V SM AC, process images and physical I/O, and the one
  operand decoder (I0.0, VW100, &VB100, *AC1, +725, ...) → memory accessors;
- :mod:`.codegen` — inline Python source for the hottest instructions (the ideal-CPU fast path);
- :mod:`.timers` — TON/TONR/TOF with the three update rules by resolution (1/10/100 ms);
- :mod:`.instructions` — one small function per instruction, compiled to Python callables;
- :mod:`.cpu` — the scan cycle, timed interrupts preempting at instruction boundaries;
- :mod:`.run` — :func:`run_listing`, the API the emulator uses;
- :mod:`.native` — the parsed listing translated to C (``native_runtime.h``: the CPU model above
  in C), built through the build cache and run natively, bit-identical to the interpreter.
"""

from emulator.s7200.run import RunResult, run_listing  # noqa: F401
