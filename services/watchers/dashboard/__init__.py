"""The live web dashboard of a run (`adfq-train dashboard`, `launch --dashboard`)."""
