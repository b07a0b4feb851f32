"""`python -m bennunet_train.suite_cli` = `bennunet-train-suite` without installing the package."""

from .suite import main_suite

if __name__ == "__main__":
    main_suite()
