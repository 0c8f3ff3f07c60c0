"""System identification of the stage (the paper's Step 1, Sec. II.B): excitation generators and the
identification session (sans-I/O step objects, RT path), the frequency-response estimate (H1, Welch, coherence),
importers of measured responses, the fits (Eq. 1's second-order model, a modal model), and the stage file they
produce. docs/method.md section 6."""
