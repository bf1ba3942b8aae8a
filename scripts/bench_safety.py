"""Cost of the braking-barrier safety layer at N = 1,000 (issue 12): see encircle.experiments.bench_safety."""

from encircle.experiments.bench_safety import main

if __name__ == "__main__":
    main()
