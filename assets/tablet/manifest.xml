<?xml version='1.0' encoding='UTF-8'?>
<!-- The sar-adapt tablet page as a NAOqi application. install.sh copies this
     folder to ~/.local/share/PackageManager/apps/sar-adapt/, whose html/ the
     robot serves at http://198.18.0.1/apps/sar-adapt/ (the tablet reaches the
     head at 198.18.0.1); the shim shows html/index.html with
     ALTabletService.showWebview(url). -->
<package uuid="sar-adapt" version="0.1.0">
    <names>
        <name lang="en_US">sar-adapt</name>
    </names>
    <supportedLanguages>
        <language>it_IT</language>
        <language>en_US</language>
    </supportedLanguages>
    <descriptionLanguages>
        <language>en_US</language>
    </descriptionLanguages>
    <contents />
</package>
