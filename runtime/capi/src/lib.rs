//! aeronav's C ABI (aeronav.h): opaque handles over the navigator for flight stacks, simulators and Python.
