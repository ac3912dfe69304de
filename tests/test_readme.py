import pathlib
import re


def test_readme_api_tour_runs():
    text = (pathlib.Path(__file__).parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python block"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert "results" in namespace


def test_readme_measurement_example_runs():
    text = (pathlib.Path(__file__).parents[1] / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    block = next(b for b in blocks if "wj.Average(" in b)
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)
    assert namespace["a"].windows == 3 and len(namespace["ramp"].fluid) == 2


def test_results_pages_and_readme_summary_are_current():
    """The README's results and performance summaries are regenerated from the results pages'
    generated tables (experiments/readme_summary.py) and must equal what the README holds;
    every link from the README to a document resolves."""
    import subprocess
    import sys

    root = pathlib.Path(__file__).parents[1]
    done = subprocess.run([sys.executable, "readme_summary.py", "--check"],
                          cwd=root / "experiments", capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    text = (root / "README.md").read_text()
    for link in re.findall(r"\]\(((?:docs|figures)/[^)#]+)", text):
        assert (root / link).exists(), link
    assert len(text.splitlines()) <= 360  # "a README a user reads in ten minutes"


def test_readme_summary_keeps_claims_and_leaves_the_why_rows_on_the_page():
    """A claims table's rows reach the README summary, but those measuring why a claim
    deviates ("why ..."); a claim measured in two blocks keeps the later block's row."""
    import sys

    sys.path.insert(0, str(pathlib.Path(__file__).parents[1] / "experiments"))
    import readme_summary

    head = "| claim | thesis | ours | deviation | command |\n|---|---|---|---|---|\n"
    page = (f"<!-- a:start -->\n{head}| theta_F | 30 | 37 | +7 | c |\n"
            "| why theta_F is high: the steps | - | holds | steps | c |\n<!-- a:end -->\n"
            f"<!-- b:start -->\n{head}| theta_F | 30 | 32 | +2 | c |\n<!-- b:end -->\n")
    assert readme_summary.claims(page) == [["theta_F", "30", "32", "+2"]]


def test_results_pages_regenerate_from_the_stored_json():
    """Every generated block of the results pages, the performance page and the README is what
    the stored JSON gives (experiments/regenerate.py --check runs every summary, replot and
    --readme-only in a scratch copy of the tree and compares the documents)."""
    import subprocess
    import sys

    root = pathlib.Path(__file__).parents[1]
    done = subprocess.run([sys.executable, str(root / "experiments" / "regenerate.py"),
                           "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
