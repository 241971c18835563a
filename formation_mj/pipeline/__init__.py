"""The run pipeline: scenario files (`scenario`), the run loop (`runner`), the arrays a run
records (`recorder`), its metrics (`metrics`), plots (`plots`) and the files it writes
(`output`)."""
