from navwm_cli.cli.app import main

main()
