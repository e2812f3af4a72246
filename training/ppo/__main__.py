from training.ppo.cli import main

main()
