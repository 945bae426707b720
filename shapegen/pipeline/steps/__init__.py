"""The demo's steps, one module each, in the order :mod:`shapegen.pipeline.demo` runs them.

Each module's ``run(run, section, out)`` computes through the module that owns the work, records
its numbers into ``out`` (a :class:`~shapegen.pipeline.results.View` of ``/steps/<key>``) and
lays out its report section with cells quoted from ``out``.
"""
