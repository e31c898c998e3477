from peglab.cli import main

main()
