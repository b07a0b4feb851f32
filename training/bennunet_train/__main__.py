"""`python -m bennunet_train COMMAND ...`, the console scripts without installing the package:
train, train-suite, export, quantize, report, plot-eval, plot-replay, plot-track, plot-refine, plot-levels, plot-crops, experiment, results, levers, export-trunk, recover-trunk, limb-centre, answer-law."""

import sys

from . import answerlaw, cropplot, evalplot, experiment, levelsplot, levers, limb, recover, refineplot, replayplot, report, results, suite, trackplot, train, trunk

COMMANDS = {"train": train.main, "train-suite": suite.main_suite, "export": suite.main_export, "quantize": suite.main_quantize, "report": report.main, "plot-eval": evalplot.main, "plot-replay": replayplot.main, "plot-track": trackplot.main, "plot-refine": refineplot.main, "plot-levels": levelsplot.main, "plot-crops": cropplot.main,
            "experiment": experiment.main, "results": results.main, "levers": levers.main, "export-trunk": trunk.main, "recover-trunk": recover.main, "limb-centre": limb.main, "answer-law": answerlaw.main}


def main():
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        print(f"usage: python -m bennunet_train {{{','.join(COMMANDS)}}} ...", file=sys.stderr)
        sys.exit(2)
    cmd = sys.argv[1]
    COMMANDS[cmd](sys.argv[2:])


if __name__ == "__main__":
    main()
