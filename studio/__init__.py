"""`smoke-video studio`: a local web app to draw a sketch, generate a smoke video and simulate from its ψ.

The logic is plain, testable Python: `canvas` (sketch and erase mask from the editor's value, checked
uploads), `stages` (the three stage pipelines run one after the other, yielding after each), `run_files`
(each run's files) and `simulate_psi` (the guided simulation). `app` is the Gradio layout only; the
`smoke-video studio` command (`smoke_video.cli.studio`) loads the pipeline and serves it.
"""
