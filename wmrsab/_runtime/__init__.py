"""The compiled runtime: the generated code located and checked (generated), compiled once into a
cache (compile), the whole-horizon driver (driver.c), the back ends that run it (engine) and the
integrator's phi matrices (etd)."""
