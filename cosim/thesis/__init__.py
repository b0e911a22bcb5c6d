"""The thesis's simulation study (Erlandsson 2007, chapters 6 and 7), re-run with our code and
held against its findings: ``studies`` says what to run, ``findings`` what the thesis found and
how we judge our numbers against it, ``report`` draws the figures and writes the report."""
